"""The corner topics of one output message set, every corner in one compiled call (numba).

:meth:`~.vehicle_estimator.VehicleEstimator.frames` fills three flat buffers (values, one-sigma
values, validity; layout :mod:`.frames`) from each corner's nowcast, then flags a corner whose
outputs leave their physical range invalid and reads the drive offset's quantisation floor at
the nowcast angle. With every corner on the compiled backend (:class:`~.fastukf.NumbaCorner`)
those steps are one call of :func:`nowcast_frames` per message instead of four compiled calls
and the Python between them: per corner the same kernel (:func:`~.fastukf.nowcast_corner`) on
the same arguments, so the buffers are the same numbers, bit for bit
(``test/estimation/test_fastframes.py`` checks it against the per-corner path).
"""
from __future__ import annotations

import numpy as np

from ..model import fast
from .fastukf import OK, PROCESS_NONFINITE, nowcast_corner

#: columns of the per-corner constants of a filter and its backend (:func:`nowcast_frames` ``const``)
C_SCALE_SQ, C_RATING, C_THETA_LO = range(3)
#: columns of the per-message corner state (``dyn``): filter time, actuator ring-buffer span,
#: data not stale, nowcast asked for (initialised, inside the prediction horizon), and the
#: settings read at every call (RK4 substep, the drive's lag)
D_T0, D_LO, D_HI, D_OK, D_ACTIVE, D_MAX_SUBSTEP, D_LAG = range(7)


@fast._jit()
def nowcast_frames(xs, Ps, bufs, Wms, Wcs, pvs, qpars, grids, floors, const, dyn, t, strap, mset, dest,
                   sg_template, lo, hi, corner_of, theta_at, V, SG, VALID, status, implausible, floor_sd):
    """Every corner's nowcast row into the buffers V, SG, VALID (reset first: values NaN,
    one-sigma ``sg_template``, invalid), as :meth:`~.fastukf.NumbaCorner.nowcast_row` corner
    after corner, then the plausibility check and the offset floor's table.

    Per corner j: ``status[j]`` the nowcast's status (-1: not asked for; on a sigma-point
    failure the corners after j are not computed, as the reference raises there);
    ``implausible[j]``: an output flagged valid lies outside ``[lo, hi]`` (or is not finite),
    and then every entry of the corner is flagged invalid (``corner_of``: each entry's
    corner); ``floor_sd[j]``: the offset floor ``np.interp(theta, grids[j], floors[j])`` at
    the buffer's theta (NaN where theta is not finite). Returns the number of corners computed."""
    nc = dest.shape[0]
    V[:] = np.nan
    SG[:] = sg_template
    VALID[:] = False
    for j in range(nc):
        status[j] = -1
        implausible[j] = False
        floor_sd[j] = np.nan
    for j in range(nc):
        if dyn[j, D_ACTIVE] == 0.0:
            continue
        st = nowcast_corner(xs[j], Ps[j], Wms[j], Wcs[j], const[j, C_SCALE_SQ], pvs[j], dyn[j, D_T0], t,
                            dyn[j, D_MAX_SUBSTEP], qpars[j], bufs[j], int(dyn[j, D_LO]), int(dyn[j, D_HI]),
                            dyn[j, D_LAG], const[j, C_RATING], strap, const[j, C_THETA_LO], mset,
                            dyn[j, D_OK] != 0.0, dest[j], V, SG, VALID)
        status[j] = st
        if st != OK and st != PROCESS_NONFINITE:
            return j + 1
    for k in range(V.size):
        if VALID[k] and not (V[k] >= lo[k] and V[k] <= hi[k]):
            implausible[corner_of[k]] = True
    for k in range(V.size):
        if implausible[corner_of[k]]:
            VALID[k] = False
    for j in range(nc):
        th = V[theta_at[j]]
        if th == th:
            floor_sd[j] = np.interp(th, grids[j], floors[j])
    return nc
