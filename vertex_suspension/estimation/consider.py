"""Consider covariance of the outputs for uncertain model parameters (Schmidt-Kalman style).

The filter's state covariance says how well it knows [theta, theta_dot, tau, b] *given its
model*. The forces, phi, the wheel load and the drive's offset are then read through that
model, so a parameter that is only known to some per cent (masses, spring rates, the bushing
rate, mount coordinates, the load share) leaves an error that no amount of data removes while
the parameter is not estimated. A Schmidt-Kalman filter carries such parameters as "consider"
states: never corrected, but their covariance enters the outputs'. This module adds that term
at the output level, under the quasi-static approximation:

    sigma_c,q(theta)^2 = sum_i (q_qs(theta; p + sigma_i e_i) - q_qs(theta; p))^2

for each output q, from the exact quasi-static solution of the corner (:func:`~..model.statics.
quasi_static`) at the estimated swingarm angle, one parameter perturbed by its one-sigma at a
time. The drive's offset is the quasi-static actuator length's sensitivity (what the filter
learns b from at rest). Tabulated once per corner model over the travel, read by
interpolation at each frame; the reported sigma is sqrt(sigma_filter^2 + sigma_c^2).

The parameter sigmas (:class:`ConsiderSettings`) are assumptions, stated where they are used:
the dissertation gives tolerances for none of them. Dynamic effects (lag, damping) are not
in this term; the model-gap monitor (:mod:`.monitor`) covers what it cannot.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from ..model import units as u
from ..model.dynamics import CornerModel, member_outputs
from ..model.params import CornerParams
from ..model.statics import quasi_static

#: the outputs that get a consider term (the others: theta, theta_dot, phi_dot, tau are not
#: read through uncertain parameters at rest)
CONSIDER_OUTPUTS = ("phi", "see_force", "go_force", "actuator_force", "wheel_load", "actuator_offset")


def _scaled(key: str, rel: float):
    return lambda p: {key: _get(p, key) * (1.0 + rel)}


def _get(p: CornerParams, key: str):
    grp, leaf = key.split(".", 1)
    return getattr(getattr(p, grp), leaf)


def _shifted(key: str, dx: float, dy: float):
    def f(p: CornerParams):
        x, y = _get(p, key)
        return {key: (x + dx, y + dy)}
    return f


@dataclass(frozen=True)
class ConsiderSettings:
    """One-sigma uncertainties of the considered parameters (assumptions, see the docs)."""

    mass_rel: float = 0.05            #: sprung and swingarm masses
    go_rate_rel: float = 0.10         #: GO spring rates
    bushing_rate_rel: float = 0.30    #: SEE bushing + strap rate, and the load cell's member
    mount_sigma: float = 0.1 * u.IN   #: lever pivot and SEE lower mount, each axis [m]
    load_share_sigma: float = 0.02    #: fraction of the sprung mass
    grid: int = 121                   #: angles over the travel of the table
    #: the parameters considered. Default: only the least certain one, the bushing + strap
    #: (or load-cell member) rate, +-30 %: the robustness matrix shows it is the one the
    #: nominal filter is overconfident about (phi and the drive's offset, 0-40 % coverage).
    #: Adding the others covers their perturbations too, at the price of sigmas 5-100x the
    #: error on the clean corner (measured; docs/estimator_robustness.md).
    parameters: tuple[str, ...] = ("sea.bushing_rate",)

    def perturbations(self, p: CornerParams) -> dict[str, dict]:
        """name -> with_values() changes of one parameter by its one-sigma."""
        out = {
            "sprung_mass": _scaled("rover.sprung_mass", self.mass_rel)(p),
            "swingarm_mass": _scaled("rover.swingarm_mass", self.mass_rel)(p),
            "go.k_upper": _scaled("go.k_upper", self.go_rate_rel)(p),
            "go.k_lower": _scaled("go.k_lower", self.go_rate_rel)(p),
            "sea.bushing_rate": (_scaled("sea.load_cell_rate", self.bushing_rate_rel)(p) if p.load_cell
                                 else _scaled("sea.bushing_rate", self.bushing_rate_rel)(p)),
        }
        for key in ("sea.pivot_mount", "sea.lower_spring_mount_xy"):
            out[key + ".x"] = _shifted(key, self.mount_sigma, 0.0)(p)
            out[key + ".y"] = _shifted(key, 0.0, self.mount_sigma)(p)
        out["load_share"] = {"load_share": p.load_share + self.load_share_sigma}
        keep = {k for k in out if any(k == q or k.startswith(q + ".") for q in self.parameters)}
        unknown = [q for q in self.parameters if not any(k == q or k.startswith(q + ".") for k in out)]
        if unknown:
            raise ValueError(f"consider: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(out)}")
        return {k: v for k, v in out.items() if k in keep}


ALL_PARAMETERS = ("sprung_mass", "swingarm_mass", "go.k_upper", "go.k_lower", "sea.bushing_rate",
                  "sea.pivot_mount", "sea.lower_spring_mount_xy", "load_share")


def _qs_outputs(model: CornerModel, theta: np.ndarray) -> np.ndarray:
    qs = quasi_static(model, theta)
    k = model.snapshot_at_phi(theta, qs.phi)
    wheel = member_outputs(model, k)["wheel_load"]
    return np.column_stack([qs.phi, qs.member_force, qs.go_force, qs.actuator_force, wheel, qs.d])


@dataclass
class ConsiderTable:
    """sigma_c of each of :data:`CONSIDER_OUTPUTS` over the travel of one corner model."""

    theta: np.ndarray
    sigma: np.ndarray                         #: (grid, outputs)
    contributions: dict[str, np.ndarray] = field(default_factory=dict)   #: per parameter, (grid, outputs)

    @classmethod
    def build(cls, model: CornerModel, settings: ConsiderSettings = ConsiderSettings()) -> "ConsiderTable":
        p = model.params
        lo, hi = p.rover.swingarm_range
        theta = np.linspace(lo, hi, settings.grid)
        base = _qs_outputs(model, theta)
        contrib = {}
        for name, change in settings.perturbations(p).items():
            q = p.with_values(**change) if "load_share" not in change else p.replace(**change)
            try:
                out = _qs_outputs(CornerModel(q, extra=list(model.extra) if hasattr(model, "extra") else []), theta)
            except ValueError:             # no quasi-static pose somewhere: that parameter is not considered there
                out = base.copy()
            contrib[name] = np.nan_to_num(out - base)
        sig = np.sqrt(sum(c**2 for c in contrib.values())) if contrib else np.zeros_like(base)
        if p.load_cell:            # the load cell measures the member force itself
            sig[:, CONSIDER_OUTPUTS.index("see_force")] = 0.0
        return cls(theta, sig, contrib)

    def at(self, theta: float) -> dict[str, float]:
        """sigma_c of each output at swingarm angle theta (linear interpolation; clamped to the
        travel; a non-finite angle reads the table's first row)."""
        grid, rows = self._grid_list, self._rows
        th = float(theta)
        if not math.isfinite(th) or th <= grid[0]:
            row = rows[0]
        elif th >= grid[-1]:
            row = rows[-1]
        else:
            i = bisect.bisect_right(grid, th)
            w = (th - grid[i - 1]) / (grid[i] - grid[i - 1])
            row = [(1.0 - w) * a + w * b for a, b in zip(rows[i - 1], rows[i])]
        return dict(zip(CONSIDER_OUTPUTS, row))

    def __post_init__(self) -> None:
        self._grid_list = self.theta.tolist()
        self._rows = self.sigma.tolist()


def combine(sigmas: dict[str, float], consider: dict[str, float]) -> dict[str, float]:
    """The filter's one-sigma values with the consider term added in quadrature."""
    out = dict(sigmas)
    for q, c in consider.items():
        if q in out:
            out[q] = float(np.hypot(out[q], c))
    return out
