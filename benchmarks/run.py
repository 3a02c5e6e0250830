"""Run every benchmark and print the medians.

    python benchmarks/run.py            # a table
    python benchmarks/run.py --json     # one JSON object of medians
    python benchmarks/run.py --only impulse_10s_ms,sweep_1000_ms

Each ``benchmarks/bench_*.py`` module exposes ``BENCHMARKS``: a mapping of figure name to a
zero-argument function that returns that figure (already a median over its own repeats, in
the unit its name states). Figures are medians or ratios, never single timings: this machine is
shared and noisy.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def collect() -> dict:
    benches: dict = {}
    for path in sorted(HERE.glob("bench_*.py")):
        spec = importlib.util.spec_from_file_location(path.stem, path)
        mod = importlib.util.module_from_spec(spec)
        assert spec.loader is not None
        spec.loader.exec_module(mod)
        benches.update(mod.BENCHMARKS)
    return benches


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--only", help="comma-separated figure names")
    args = ap.parse_args()
    benches = collect()
    names = args.only.split(",") if args.only else list(benches)
    results = {}
    for name in names:
        results[name] = benches[name]()
        if not args.json:
            print(f"{name:28s} {results[name]:.4g}", flush=True)
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
