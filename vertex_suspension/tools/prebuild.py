"""Build every compiled kernel ahead of use: ``python3 -m vertex_suspension.tools.prebuild``.

The set-up's step (``bash .ci/setup``): :func:`vertex_suspension.ros.warmup.warm_up` (the node's
and the replay's kernels, as a colcon build caches them), then :func:`warm_up_rest`, the kernels
off that path, so that no command and no test compiles one on first use. Here in the tools
layer because it reaches the diagnosis's kernels too.
"""
from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np

from ..diagnosis.compiled import compiled
from ..estimation import fastoutputs, fastukf
from ..model import fast as F
from ..model.dynamics import CornerModel
from ..model.kinematics import Geometry
from ..ros.node_params import defaults, make_estimator
from ..ros.warmup import warm_up


def warm_up_rest(values: dict[str, Any] | None = None) -> None:
    """The compiled kernels off the node's and the replay's path, built and cached too: the
    batch, array and scalar forms of the acceleration, the compiled statics, the output-row kernel
    (tune), the generic UKF prediction, the diagnosis's compiled nominal corner (SYNTHETIC data
    generation, identify), and the frames' kernel for rovers of one to three corners. Without
    this they compile on first use, in the first command or test that needs them (tens of
    seconds)."""
    est = make_estimator(values if values is not None else defaults())
    p = est.config.corner(est.corner_names[0])
    pv = F.pack(p)
    th = np.linspace(0.1, 0.4, 8)
    z = np.zeros(8)
    d = np.asarray(Geometry.from_params(p).actuator_length(0.26, 0.0), np.float64).ravel()
    dd = np.full(8, float(d[0]))
    F.acceleration_array(th, z, dd, z, z, pv)
    # the inlined kernels called on their own (scalars): the acceleration, its kinematics and forces
    F.acceleration(0.26, 0.0, float(d[0]), 0.0, 0.0, pv)
    F._kinematics(0.26, 0.0, float(d[0]), 0.0, pv)
    for exact in (True, False):
        kin = F._kinematics_of(0.26, 0.0, float(d[0]), 0.0, pv, exact)
        F._forces(0.26, 0.0, 0.0, kin, pv)
    F.go_spring_force(0.0, pv)
    F.see_member_law(0.0, pv)
    F.simulate_batch([p, p], np.array([0.26, 0.27]), 0.0, 0.05, actuator=float(d[0]))
    F.quasi_static_fast(p, th)
    fastoutputs.evaluate(pv, np.column_stack([th, z, z, z]), dd, 0.0, 1.0e4, 1.0e4, -0.2)
    f = est.pipelines[est.corner_names[0]].estimator.ufilter
    n = len(f.x)
    sig = np.ascontiguousarray(np.tile(f.x, (2 * n + 1, 1)))
    fastukf.predict_moments(sig, f.Wm, f.Wc, np.eye(n) * 1e-6, float(getattr(f, "c_redraw", 0.0)))
    twin = compiled(CornerModel(p))
    twin.acceleration(0.0, th, z, dd, z)
    twin.mass(th)
    # the frames' kernel takes one tuple entry per corner: a rover of fewer corners (the
    # ``corners`` parameter) is another compiled version
    base = dict(values if values is not None else defaults())
    for k in (1, 2, 3):
        warm_up({**base, "corners": list(base["corners"])[:k]}, thorough=False)


def main(argv: list[str] | None = None) -> int:
    """Both warm-ups with the node's default parameters; 1 (with the reason) if one failed."""
    t0 = time.perf_counter()
    try:
        warm_up(defaults())
        warm_up_rest(defaults())
    except Exception as exc:  # noqa: BLE001 - the package works without the cache, only slower
        print(f"vertex_suspension prebuild: kernels not cached ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 1
    print(f"vertex_suspension: every compiled kernel built and cached in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
