"""The layout of the estimator's output frames, in one place.

Each corner's nowcast is one row of :data:`ROW`: the 10 outputs of the corner filter
(:data:`~.corner.OUTPUTS`), the 5 margins (:data:`~.margins.MARGINS`) and the Table 3.2 regime.
The corner topics carry parts of that row (:data:`TOPIC_QUANTITIES`), corner after corner.
The frames' values, one-sigma values and validity flags are filled into three flat buffers,
topic after topic (estimates, forces, margins, regime); :func:`destinations` gives where each
entry of a corner's row goes, and :func:`write_row` puts it there with the margins' validity
(:func:`~.margins.margin_fault`). The compiled nowcast (:func:`~.fastukf.nowcast_corner`)
runs this same :func:`write_row`, compiled.
"""
from __future__ import annotations

import numpy as np

from ..interfaces import FORCE_QUANTITIES, STATE_QUANTITIES
from .corner import OUTPUTS
from .margins import MARGINS, margin_fault

#: one corner's row: the outputs, the margins, the regime
ROW = OUTPUTS + MARGINS + ("regime",)
#: the corner topics, in buffer order, and the row entries each carries per corner
TOPIC_QUANTITIES: dict[str, tuple[str, ...]] = {"estimates": STATE_QUANTITIES, "forces": FORCE_QUANTITIES,
                                                "margins": MARGINS, "regime": ("regime",)}
#: the first margin's position in the row
MARGIN0 = len(OUTPUTS)
#: entries of a row that are margins (validity: :func:`~.margins.margin_fault`)
N_MARGIN = len(MARGINS)
#: the regime's position in the row (no one-sigma value: its sigma stays 0)
REGIME = len(ROW) - 1


def names(corners: list[str]) -> dict[str, list[str]]:
    """The names of each corner topic's entries, ``<corner>/<quantity>``."""
    return {topic: [f"{c}/{q}" for c in corners for q in qs] for topic, qs in TOPIC_QUANTITIES.items()}


def spans(n_corners: int) -> list[tuple[int, int]]:
    """Each corner topic's slice of the flat buffers."""
    ends = np.cumsum([0] + [len(qs) * n_corners for qs in TOPIC_QUANTITIES.values()])
    return [(int(ends[k]), int(ends[k + 1])) for k in range(len(TOPIC_QUANTITIES))]


def destinations(n_corners: int) -> np.ndarray:
    """(n_corners, len(ROW)) int64: where entry c of corner j's row goes in the flat buffers."""
    dest = np.full((n_corners, len(ROW)), -1, np.int64)
    for (a, _), qs in zip(spans(n_corners), TOPIC_QUANTITIES.values()):
        for j in range(n_corners):
            for k, q in enumerate(qs):
                dest[j, ROW.index(q)] = a + len(qs) * j + k
    assert (dest >= 0).all(), "every row entry is on a topic"
    return dest


def write_row(mean, sd, theta_sigma, mset, ok, dest, V, SG, VALID):
    """One corner's row into the frame buffers at ``dest``: values ``mean``, one-sigma values
    ``sd`` (not the regime's), valid where the corner's data are not stale (``ok``) and, for
    the margins, :func:`~.margins.margin_fault` finds nothing (``theta_sigma``: the swingarm
    angle's one-sigma; ``mset``: :func:`~.margins.margin_limits`). Plain Python that numba
    also compiles (the compiled nowcast runs it)."""
    for c in range(REGIME + 1):
        k = dest[c]
        V[k] = mean[c]
        good = ok
        if c != REGIME:
            SG[k] = sd[c]
            if c >= MARGIN0 and ok:
                good = margin_fault(c - MARGIN0, mean[c], sd[c], theta_sigma, mset) == 0
        VALID[k] = good
