"""Input admission: what reaches the filters, and what an output may claim.

Every input message passes here before any filter sees it, and every message ends in exactly
one outcome, counted in a :class:`Ledger`: admitted, or rejected with a reason (a whole message),
or reset (a time jump). Rows inside an admitted message (one corner's sample) are checked for
plausibility and counted apart.

Stamps (:class:`StampAdmission`), per input stream:

* a zero stamp is rejected (``zero stamp``: a header that was never filled in);
* a stamp at or behind the stream's last one is rejected as out of order; one more than
  ``time_jump`` behind resets the estimator (a looping bag, sim time restarted);
* a stamp more than ``max_forward_jump`` ahead of the data clock (the newest admitted stamp of
  any stream) is rejected (``stamp far ahead``). When ``confirm_forward`` messages of one stream
  in a row agree on the new time base (each within ``max_forward_jump`` of the one before), the
  jump is real (the logger paused, the clock was set): the estimator resets there.

So no stamp can make the filters predict across more than ``max_forward_jump`` (the corner
filter itself re-initialises past its ``max_predict``, and the nowcast of the outputs is
bounded by :func:`nowcast_span_ok`): the work per message is bounded whatever its stamp.

Plausibility (:class:`Plausibility`): an encoder angle outside the kinematic travel by more
than ``travel_margin``, an actuator length outside the stroke by more than ``stroke_margin``
(room for the drive's power-cycle offset), a load-cell force beyond ``max_load_cell`` or an
encoder rate beyond ``max_rate`` is rejected and counted. An output is valid only inside its
physical range (:meth:`Plausibility.output_bounds`): angles inside the travel (with the same
margin), member forces below ``force_factor`` times the actuator rating, a wheel load between
a small pull (``wheel_pull``, a fraction of the rover's weight) and ``wheel_factor`` times the
rover's weight; a corner with any implausible output has all its outputs invalid.

No numba, no rclpy; nothing here integrates or fits.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..model import units as u

#: message outcome names
ADMITTED = "admitted"
RESET = "reset"


@dataclass(frozen=True)
class AdmissionSettings:
    """Limits of input admission and of output plausibility (SI)."""

    time_jump: float = 0.5                 #: s behind the stream's last stamp: reset
    max_forward_jump: float = 2.0          #: s ahead of the data clock: rejected unless confirmed
    confirm_forward: int = 3               #: messages in a row on the new time base confirm a jump
    max_entries: int = 64                  #: names per message (a message of more is rejected)
    travel_margin: float = math.radians(3.0)   #: rad beyond the kinematic travel (inputs, outputs)
    stroke_margin: float = 0.5 * u.IN      #: m beyond the actuator stroke (drive offset room)
    max_rate: float = 30.0                 #: rad/s, encoder rate channel and theta_dot output
    max_load_cell: float = 10000.0 * u.LBF  #: N, load-cell magnitude
    force_factor: float = 4.0              #: member force limit, times the actuator rating
    wheel_factor: float = 3.0              #: wheel load limit, times the rover's weight
    wheel_pull: float = 0.02               #: wheel load may dip below 0 by this fraction of the weight


class Ledger:
    """One outcome per input message, by stream: ``received == admitted + rejected + reset``.

    Messages lost before they reached the estimator (a transport that says so, such as the
    live node's sequence numbers) are counted as ``dropped`` with their reason; they were never
    received."""

    def __init__(self) -> None:
        self.received: Counter[str] = Counter()
        self.outcomes: Counter[tuple[str, str]] = Counter()
        self.dropped: Counter[tuple[str, str]] = Counter()
        self._decided: Counter[str] = Counter()

    def receive(self, stream: str) -> None:
        self.received[stream] += 1

    def decide(self, stream: str, outcome: str) -> None:
        self.outcomes[(stream, outcome)] += 1
        self._decided[stream] += 1

    def drop(self, stream: str, reason: str, n: int = 1) -> None:
        self.dropped[(stream, reason)] += int(n)

    def decided(self, stream: str) -> int:
        return self._decided[stream]

    def unaccounted(self) -> dict[str, int]:
        """Received messages of each stream without an outcome (0 everywhere, or a bug)."""
        return {s: n - self.decided(s) for s, n in self.received.items() if n != self.decided(s)}

    def as_dict(self) -> dict[str, dict]:
        streams = sorted(set(self.received) | {s for s, _ in self.outcomes} | {s for s, _ in self.dropped})
        out = {}
        for s in streams:
            rej = {o: n for (st, o), n in sorted(self.outcomes.items()) if st == s and o not in (ADMITTED, RESET)}
            out[s] = {"received": int(self.received[s]), "admitted": int(self.outcomes[(s, ADMITTED)]),
                      "reset": int(self.outcomes[(s, RESET)]), "rejected": rej,
                      "dropped": {r: n for (st, r), n in sorted(self.dropped.items()) if st == s}}
        return out

    def flat(self) -> dict[str, str]:
        """Key/values for ``/diagnostics``."""
        out = {}
        for s, d in self.as_dict().items():
            out[f"messages {s} received"] = str(d["received"])
            out[f"messages {s} admitted"] = str(d["admitted"])
            if d["reset"]:
                out[f"messages {s} reset"] = str(d["reset"])
            for k, v in d["rejected"].items():
                out[f"messages {s} rejected: {k}"] = str(v)
            for k, v in d["dropped"].items():
                out[f"messages {s} dropped: {k}"] = str(v)
        return out


class StampAdmission:
    """Per-stream stamp checks (see the module docstring). :meth:`admit` returns
    ``(outcome, reason)``: ``ADMITTED``, ``RESET`` (the caller resets, then admits the message),
    or a rejection reason."""

    def __init__(self, settings: AdmissionSettings):
        self.settings = settings
        self.clear()

    def clear(self) -> None:
        self.last: dict[str, int] = {}
        self.clock: int | None = None
        self._ahead: dict[str, tuple[int, int]] = {}     # stream -> (last far stamp, count)

    def admit(self, stream: str, stamp_ns: int) -> tuple[str, str]:
        s = self.settings
        stamp_ns = int(stamp_ns)
        if stamp_ns == 0:
            return "zero stamp", ""
        last = self.last.get(stream)
        if last is not None and stamp_ns <= last:
            if (last - stamp_ns) * 1e-9 > s.time_jump:
                return RESET, "time jumped backwards"
            return "stamp out of order", ""
        if self.clock is not None and (stamp_ns - self.clock) * 1e-9 > s.max_forward_jump:
            prev = self._ahead.get(stream)
            n = 1
            if prev is not None and 0 < (stamp_ns - prev[0]) * 1e-9 <= s.max_forward_jump:
                n = prev[1] + 1
            if n >= s.confirm_forward:
                self._ahead.pop(stream, None)
                return RESET, "time jumped forwards"
            self._ahead[stream] = (stamp_ns, n)
            return "stamp far ahead", ""
        self._ahead.pop(stream, None)
        self.record(stream, stamp_ns)
        return ADMITTED, ""

    def record(self, stream: str, stamp_ns: int) -> None:
        self.last[stream] = int(stamp_ns)
        self.clock = int(stamp_ns) if self.clock is None else max(self.clock, int(stamp_ns))


def nowcast_span_ok(t: float, t_filter: float | None, max_predict: float) -> bool:
    """The nowcast of the outputs from the filter time to ``t`` stays inside the filter's
    prediction horizon (longer: the corner has no estimate at t, and nothing is integrated)."""
    return t_filter is not None and 0.0 <= t - t_filter <= max_predict


class Plausibility:
    """Physical ranges of one corner's inputs and outputs (from its parameters)."""

    def __init__(self, params, settings: AdmissionSettings):
        s = settings
        lo, hi = params.rover.swingarm_range
        self.theta = (float(lo) - s.travel_margin, float(hi) + s.travel_margin)
        self.d = (float(params.sea.min_length) - s.stroke_margin, float(params.sea.max_length) + s.stroke_margin)
        self.max_rate = float(s.max_rate)
        self.max_load_cell = float(s.max_load_cell)
        weight = float(params.rover.total_mass * params.rover.g)
        force = float(s.force_factor * params.sea.actuator_force_rating)
        self.outputs: dict[str, tuple[float, float]] = {
            "theta": self.theta, "theta_dot": (-self.max_rate, self.max_rate),
            "see_force": (-force, force), "go_force": (-force, force), "actuator_force": (-force, force),
            "wheel_load": (-s.wheel_pull * weight, s.wheel_factor * weight)}

    def encoder(self, theta: float, velocity: float | None) -> str:
        """'' if plausible, else the rejection reason."""
        if not self.theta[0] <= theta <= self.theta[1]:
            return "outside the travel"
        if velocity is not None and abs(velocity) > self.max_rate:
            return "rate implausible"
        return ""

    def actuator(self, d: float) -> str:
        return "" if self.d[0] <= d <= self.d[1] else "outside the stroke"

    def load_cell(self, force: float) -> str:
        return "" if abs(force) <= self.max_load_cell else "force implausible"

    def output_bounds(self, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds for the quantities ``names`` (unbounded where none)."""
        lo = np.array([self.outputs.get(q, (-np.inf, np.inf))[0] for q in names])
        hi = np.array([self.outputs.get(q, (-np.inf, np.inf))[1] for q in names])
        return lo, hi


def bounds_table(plaus: Mapping[str, Plausibility], corners: list[str], layout: list[tuple[int, str]]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bounds of each entry of a flat output buffer whose entry i is ``layout[i]`` =
    (corner index into ``corners``, quantity), and each entry's corner index."""
    lo = np.full(len(layout), -np.inf)
    hi = np.full(len(layout), np.inf)
    corner = np.array([j for j, _ in layout], np.int64)
    for i, (j, q) in enumerate(layout):
        lo[i], hi[i] = plaus[corners[j]].outputs.get(q, (-np.inf, np.inf))
    return lo, hi, corner
