"""The actuator and load-cell gate's closed-form line fit and cached median threshold against
the formulas they replace (numpy's ``polyfit`` of the last accepted samples and ``np.median``
of the accepted residuals), on random SYNTHETIC streams with spikes, gaps, repeated stamps and
level steps: the same predictions to rounding and the same accept/reject decisions."""
from __future__ import annotations

import numpy as np

from vertex_suspension.estimation.glitch import CausalOutlierGate


class _Reference(CausalOutlierGate):
    def threshold(self) -> float:
        if len(self._resid) >= 5:
            return max(self.k * 1.4826 * float(np.median(np.abs(np.asarray(self._resid)))), self.floor)
        return 3.0 * self.floor

    def _predict(self, t: float):
        acc = [s for s in self._acc if t - s[0] <= self.max_gap * len(self._acc)]
        if not acc:
            return None
        if len(acc) == 1:
            return acc[-1][1]
        ts = np.array([s[0] for s in acc])
        xs = np.array([s[1] for s in acc])
        if np.ptp(ts) == 0.0:
            return float(np.mean(xs))
        slope, icpt = np.polyfit(ts - ts[-1], xs, 1)
        return float(icpt + slope * (t - ts[-1]))


def test_closed_form_gate_equals_the_polyfit_and_median_reference():
    rng = np.random.default_rng(11)
    worst, decisions = 0.0, 0
    for _ in range(12):
        fast, ref = CausalOutlierGate(floor=1e-4), _Reference(floor=1e-4)
        t, level = 0.0, 0.0
        for _ in range(1500):
            u = rng.random()
            t += 0.0 if u < 0.01 else (0.1 if u < 0.03 else 0.01 * (1.0 + 0.3 * rng.random()))
            if rng.random() < 0.003:
                level += 0.02                       # a real step: the gate re-bases on it
            x = 0.05 * np.sin(t) + level + 1e-4 * rng.standard_normal()
            if rng.random() < 0.03:
                x += rng.choice([-1.0, 1.0]) * 0.01     # spikes
            pf, pr = fast._predict(t), ref._predict(t)
            assert (pf is None) == (pr is None)
            if pf is not None:
                worst = max(worst, abs(pf - pr))
            assert abs(fast.threshold() - ref.threshold()) <= 1e-9 * ref.threshold()
            assert fast.accept(t, x) == ref.accept(t, x)
            decisions += 1
        assert fast.n_rejected == ref.n_rejected > 0 and fast.n_rebased == ref.n_rebased
    assert worst < 1e-12 and decisions == 12 * 1500
