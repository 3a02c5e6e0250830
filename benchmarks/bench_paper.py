"""The reproduction report (``vertex-suspension paper``).

* ``paper_reduced_s``: every row on the reduced grids, with the reduced cross-validation (the
  setting the test runs); median of 3 runs [s]. Target: <= 60 s.
* ``paper_full_s``: the full run (the chapter 2.3.5 grid over 19 weights, the 4.1.4 band at
  0.05 in, the full cross-validation); one run [s], it takes minutes.
"""
from __future__ import annotations

import statistics
import tempfile
import time

from vertex_suspension.tools.paper.cli import cmd_paper


def _run_s(reduced: bool) -> float:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        cmd_paper(out=out, reduced=reduced, quiet=True)
        return time.perf_counter() - t0


def paper_reduced_s() -> float:
    return statistics.median(_run_s(True) for _ in range(3))


def paper_full_s() -> float:
    return _run_s(False)


BENCHMARKS = {"paper_reduced_s": paper_reduced_s, "paper_full_s": paper_full_s}
