"""Sim-to-real gap diagnosis (issue 5).

* ``diagnose_s``: the diagnosis (full candidate library) of the bundled bags (``bags/``,
  SYNTHETIC): training = the 300 s sweep and the four training impulse runs
  (``impulse_00`` .. ``impulse_03``), held out = the four test runs (``impulse_04`` ..
  ``impulse_07``). Reading the bags is not timed. One run (it takes a minute or more);
  target <= 300 s.
* ``diagnose_l14_s``: the same for chapter 4's case generated in memory (SYNTHETIC): a 300 s
  sweep plus six impulse runs for training, a 100 s sweep plus three runs held out, the L14
  caster-bar geometry injected.
"""
from __future__ import annotations

import time
from pathlib import Path

from vertex_suspension.model.params import load_config

HERE = Path(__file__).resolve().parent


def _bundled():
    from vertex_suspension.diagnosis import data as D
    p = load_config().corner("fr")
    bags = HERE.parent / "bags"
    train = D.load([bags / "sweep", *[bags / f"impulse_0{i}" for i in range(4)]])
    hold = D.load([bags / f"impulse_0{i}" for i in range(4, 8)])
    return p, train, hold


def _l14():
    from vertex_suspension.diagnosis import generate as G
    from vertex_suspension.sim import injected as I
    p = load_config().corner("fr")
    eff = ("geometry", I.caster_bar_for_wheel(p, I.l14_wheel(p)))
    return p, G.generate(p, eff, G.BENCH_TRAIN, 11), G.generate(p, eff, G.BENCH_HOLDOUT, 12)


def _time(make) -> float:
    from vertex_suspension.diagnosis.engine import diagnose
    p, train, hold = make()
    t0 = time.perf_counter()
    diagnose(p, train, hold, progress=False)
    return time.perf_counter() - t0


def diagnose_s() -> float:
    return _time(_bundled)


def diagnose_l14_s() -> float:
    return _time(_l14)


BENCHMARKS = {"diagnose_s": diagnose_s, "diagnose_l14_s": diagnose_l14_s}
