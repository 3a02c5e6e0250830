"""Build the compiled (numba) kernels ahead of use: ``python3 -m vertex_suspension.ros.warmup``.

The kernels are compiled on first use and cached on disk (numba's cache, beside the modules or
in ``NUMBA_CACHE_DIR``). Compiling them takes tens of seconds, so a first replay or node start
after installing would otherwise run far below real time. The set-up (``bash .ci/setup``,
through :mod:`vertex_suspension.tools.prebuild`, which builds the other kernels too) and a colcon
build (the ``build_py`` step of ``setup.py``) run it once, so that the first replay or node
start loads the cached kernels instead. The node also calls :func:`warm_up` at
start, in a thread, and says ``compiling`` in ``/diagnostics`` until it is done.

No rclpy here.
"""
from __future__ import annotations

import sys
import time
from typing import Any

from . import node_params as P


def warm_up(values: dict[str, Any] | None = None, thorough: bool = True) -> None:
    """Run a throw-away estimator over a few samples so that every kernel of the node's and the
    replay's path is compiled or loaded (numba cache) before the first real message: the first
    outputs then come as fast as the rest. ``thorough``: also a short SYNTHETIC impulse with
    spurious samples (the set-up's step: every kernel built and cached); the node's start does
    the quick part only (the cache then serves the rest on first use, in milliseconds)."""
    from ..model.kinematics import Geometry

    est = P.make_estimator(values if values is not None else P.defaults())
    names = list(est.corner_names)
    g = Geometry.from_params(est.config.corner(names[0]))
    theta = 0.26
    d = float(g.actuator_length(theta, 0.0)[0])
    load_cells = [c for c in names if est.config.corner(c).load_cell]
    for k in range(40):             # past the glitch filter's lookahead and the filter's start
        st = 1_000_000_000 + k * 10_000_000
        est.actuator(st, names, [d] * len(names), [0.0] * len(names))
        for c in load_cells:                 # the load-cell update's kernel too
            est.load_cell(c, st, 0.0)
        est.imu(st, 0.0, 0.0, 0.0, 1.0)
        est.swingarm(st, names, [theta + 1e-4 * (k % 3)] * len(names))
    est.frames(st + 500_000_000)                                   # a nowcast ahead (the watchdog's)
    est.swingarm(st + 3600 * 1_000_000_000, names, [theta] * len(names))   # a stamp far ahead
    if not thorough:
        return
    # a SYNTHETIC obstacle impulse with the logger's spurious samples on every corner: the paths
    # of the filter a constant input never takes (innovation gate, gate recovery, impulse
    # detection, the glitch filter's rejections)
    from ..model.dynamics import CornerModel
    from ..sim.synthetic import SensorModel, impulse_scenario, record

    est = P.make_estimator(values if values is not None else P.defaults())
    recs = {}
    for i, c in enumerate(names):
        m = CornerModel(est.config.corner(c))
        recs[c] = record(m, impulse_scenario(m, theta_deg=15.0, magnitude=8000.0, duration=0.1, t0=0.4, t_end=1.2),
                         SensorModel(), seed=i)
    n = min(len(r.actuator_t) for r in recs.values())
    for k in range(n):
        st = 1_000_000_000 + int(round(recs[names[0]].actuator_t[k] * 1e9))
        est.actuator(st, names, [recs[c].actuator_d[k] for c in names], [recs[c].actuator_velocity[k] for c in names])
        for c in load_cells:
            if recs[c].load_cell_force is not None:
                est.load_cell(c, st, float(recs[c].load_cell_force[k]))
        est.imu(st, 0.0, 0.0, 0.0, 1.0)
        est.swingarm(st, names, [recs[c].encoder_theta[min(k, len(recs[c].encoder_theta) - 1)] for c in names],
                     [recs[c].encoder_velocity[min(k, len(recs[c].encoder_velocity) - 1)] for c in names])


def main(argv: list[str] | None = None) -> int:
    """``--config PATH``: the corner configuration to build the throw-away estimator from (a
    build step, before the share directory with the bundled one is installed)."""
    argv = sys.argv[1:] if argv is None else argv
    values = P.defaults()
    if len(argv) == 2 and argv[0] == "--config":
        values["config_path"] = argv[1]
    t0 = time.perf_counter()
    try:
        warm_up(values)
    except Exception as exc:  # noqa: BLE001 - the package works without the cache, only slower
        print(f"vertex_suspension warm-up: kernels not cached ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 1
    print(f"vertex_suspension: compiled kernels built and cached in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
