"""Design and tuning tools (issue 6).

* ``design_grid_s``: the full chapter 2.3.5 grid (576 lever placements x 225 single-rate and
  81,000 dual-rate springs, 60 angles over the travel) for one weight, 2600 lbf, eq. 2.6 wheel
  moment; median of 3 runs [s]. Target: <= 60 s.
* ``tune_s``: the chapter 4.1.4 optimiser with all four green-list settings free (continuous
  rates); median of 3 runs [s]. Target: <= 30 s.
"""
from __future__ import annotations


from vertex_suspension.tools.design import compute as design

from vertex_suspension.tools.tune import compute as tune
from vertex_suspension.model.params import load_config

from _common import median_seconds  # noqa: E402


def design_grid_s() -> float:
    p = load_config().corner("fr")
    return median_seconds(lambda: design.search(p, design.DesignSpace(), [2600.0], "conservative"))


def tune_s() -> float:
    p = load_config().corner("fr")
    return median_seconds(lambda: tune.optimise(p, ["preload", "crossover", "k_upper", "k_lower"]))


BENCHMARKS = {"design_grid_s": design_grid_s, "tune_s": tune_s}
