"""The estimator's robustness matrix on SYNTHETIC data: is it honest when the model is wrong?

Each case simulates one corner of a "real" rover that is *not* the filter's model - an
injected effect at its default range (:mod:`.injected`) or one parameter perturbed (masses
+-5 %, GO rates +-10 %, bushing/strap rate +-30 %, mount coordinates by 0.1 in, actuator lag
+-50 %, load share +-0.02) - records it through the synthetic sensors, and runs the *nominal*
estimator on it. Per output (phi, SEE force, actuator force, wheel load, and the drive's
offset) and over the samples the estimator flags valid: the RMSE, the share of samples within
+-2 sigma (coverage), the median of sigma / |error|, and the share of samples flagged valid.
The "clean" truth (the filter's own model) is in the matrix as the reference case; it
proves only self-consistency.

Scenarios: ``impulse`` (an obstacle impulse at 15 deg, 8 s) and ``sweep`` (one 30 s height
cycle over the travel). Options of the estimator under test (:class:`Honesty`): the consider
term (:mod:`..estimation.consider`) and the model-gap monitor (:mod:`..estimation.monitor`),
both off for the "before" matrix.
"""
from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..estimation.consider import CONSIDER_OUTPUTS, ConsiderSettings, ConsiderTable, combine
from ..estimation.corner import EstimatorSettings
from ..estimation.member_rate import MemberRate, MemberRateSettings
from ..estimation.monitor import MonitorSettings
from ..estimation.pipeline import (ACTUATOR, LOAD_CELL, CornerPipeline, PipelineSettings, feed_recording,
                                   recording_events, run_recording)
from ..model import units as u
from ..model.dynamics import CornerModel
from ..model.params import CORNER_NAMES, VertexConfig, load_config
from . import injected
from .synthetic import SensorModel, impulse_scenario, record, sweep_scenario

QUANTITIES = ("phi", "see_force", "actuator_force", "wheel_load", "actuator_offset")
#: the matrix's headline outputs (the targets apply to these)
HEADLINE = ("phi", "see_force", "actuator_force", "wheel_load")
SCENARIOS = ("impulse", "sweep")

_MOUNT = 0.1 * u.IN


def _scale(key: str, f: float):
    def g(p):
        grp, leaf = key.split(".", 1)
        return p.with_values(**{key: getattr(getattr(p, grp), leaf) * f})
    return g


def _shift(key: str, dx: float, dy: float):
    def g(p):
        grp, leaf = key.split(".", 1)
        x, y = getattr(getattr(p, grp), leaf)
        return p.with_values(**{key: (x + dx, y + dy)})
    return g


def _both(*fs):
    def g(p):
        for f in fs:
            p = f(p)
        return p
    return g


#: parameter perturbations of the truth: name -> CornerParams -> CornerParams
PERTURBATIONS = {
    "sprung_mass+5%": _scale("rover.sprung_mass", 1.05), "sprung_mass-5%": _scale("rover.sprung_mass", 0.95),
    "swingarm_mass+5%": _scale("rover.swingarm_mass", 1.05), "swingarm_mass-5%": _scale("rover.swingarm_mass", 0.95),
    "go_rates+10%": _both(_scale("go.k_upper", 1.1), _scale("go.k_lower", 1.1)),
    "go_rates-10%": _both(_scale("go.k_upper", 0.9), _scale("go.k_lower", 0.9)),
    "bushing_rate+30%": _both(_scale("sea.bushing_rate", 1.3), _scale("sea.load_cell_rate", 1.3)),
    "bushing_rate-30%": _both(_scale("sea.bushing_rate", 0.7), _scale("sea.load_cell_rate", 0.7)),
    "lever_mount_x+0.1in": _shift("sea.pivot_mount", _MOUNT, 0.0),
    "lever_mount_y+0.1in": _shift("sea.pivot_mount", 0.0, _MOUNT),
    "see_mount_x+0.1in": _shift("sea.lower_spring_mount_xy", _MOUNT, 0.0),
    "see_mount_y-0.1in": _shift("sea.lower_spring_mount_xy", 0.0, -_MOUNT),
    "load_share+0.02": lambda p: p.replace(load_share=p.load_share + 0.02),
    "load_share-0.02": lambda p: p.replace(load_share=p.load_share - 0.02),
}
#: actuator lag of the truth's drive (the filter compensates the nominal 50 ms)
LAGS = {"actuator_lag+50%": 0.075, "actuator_lag-50%": 0.025}
TRUTHS = ("clean", *injected.INJECTABLE, *PERTURBATIONS, *LAGS)


@dataclass(frozen=True)
class Honesty:
    """What the estimator under test adds to the nominal filter."""

    consider: bool = False
    monitor: bool = False
    consider_settings: ConsiderSettings = field(default_factory=ConsiderSettings)
    monitor_settings: MonitorSettings = field(default_factory=MonitorSettings)
    #: lost motion of the actuator pin the filter allows for [m] (``EstimatorSettings.pin_gap``)
    pin_gap: float = 0.0
    #: the member's rate learned online on the corners with a load cell (:mod:`..estimation.
    #: member_rate`), which there replaces the consider term's member rate (None: off)
    member_rate: MemberRateSettings | None = None
    #: parameters considered in addition on the corners without a load cell, whose member forces
    #: are read through the statics (the GO rates, the masses, the load share)
    consider_unmeasured: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        return "+".join(n for n, on in (("consider", self.consider), ("monitor", self.monitor),
                                        ("pin_gap", self.pin_gap > 0), ("member_rate", self.member_rate is not None))
                        if on) or "nominal"


@dataclass(frozen=True)
class Case:
    truth: str
    scenario: str
    corner: str
    seed: int = 0


@dataclass
class CaseResult:
    case: Case
    metrics: dict[str, dict[str, float]]   #: quantity -> rmse, coverage, sigma_ratio, valid
    alarms: int = 0                        #: monitor ERRORs raised
    first_alarm: float = float("nan")      #: s, time of the first ERROR
    #: s, time of the first frame in which the learned member rate rejected the linear member
    #: (its corner's outputs invalid; NaN: never, or the rate not learned)
    first_misfit: float = float("nan")

    def as_dict(self) -> dict:
        c = self.case
        return {"truth": c.truth, "scenario": c.scenario, "corner": c.corner, "seed": c.seed,
                "alarms": self.alarms, "first_alarm_s": self.first_alarm, "first_misfit_s": self.first_misfit,
                "metrics": self.metrics}


def truth_model(cfg: VertexConfig, truth: str, corner: str) -> tuple[CornerModel, SensorModel]:
    p = cfg.corner(corner)
    sensors = SensorModel()
    if truth == "clean":
        return CornerModel(p), sensors
    if truth in injected.INJECTABLE:
        return CornerModel(p, extra=[injected.make(truth, None, p)]), sensors
    if truth in PERTURBATIONS:
        return CornerModel(PERTURBATIONS[truth](p)), sensors
    if truth in LAGS:
        return CornerModel(p), SensorModel(actuator_lag=LAGS[truth])
    raise ValueError(f"unknown truth {truth!r}; known: {', '.join(TRUTHS)}")


#: the scenarios with a terrain torque the filter does not run (:func:`..consistency.terrain_torque`):
#: the clean data of the monitor's false-alarm rate
TERRAIN_SCENARIOS = ("impulse_terrain", "sweep_terrain")
DURATION = {"impulse": 8.0, "sweep": 30.0, "impulse_terrain": 8.0, "sweep_terrain": 30.0}


def scenario(model: CornerModel, name: str, seed: int = 0):
    """``impulse`` or ``sweep``; ``*_terrain``: the same with a terrain wheel torque added
    (half-sine bumps at Poisson times on a slow drift, drawn from its own stream of ``seed``)."""
    base = name[:-len("_terrain")] if name in TERRAIN_SCENARIOS else name
    if base == "impulse":
        sc = impulse_scenario(model, theta_deg=15.0, magnitude=3000.0, duration=0.1, t0=2.0, t_end=8.0)
    elif base == "sweep":
        sc = sweep_scenario(model, cycles=1.0, period=30.0)
    else:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS + TERRAIN_SCENARIOS)}")
    if base == name:
        return sc
    from dataclasses import replace as _replace

    from ..model.dynamics import Inputs
    from .consistency import terrain_torque
    dt = 0.01
    dist = terrain_torque(np.random.default_rng([seed, 2]), int(sc.duration / dt) + 2, dt)
    base_torque = sc.inputs.wheel_torque

    def torque(t: float) -> float:
        return base_torque(t) + float(dist[min(int(t / dt + 1e-9), dist.size - 1)])

    return _replace(sc, name=name, inputs=Inputs(sc.inputs.actuator, torque),
                    description=sc.description + ", with a terrain torque the filter does not run")


def evaluate(est, truth: dict[str, np.ndarray], valid, consider: ConsiderTable | None = None
             ) -> dict[str, dict[str, float]]:
    """Per quantity: RMSE, coverage (|error| <= 2 sigma), median sigma/|error| over the valid
    samples, and the share valid. ``valid``: one flag per sample, or per quantity a flag per
    sample (a dict, as the frames flag each entry)."""
    te = np.array([e.t for e in est])
    out = {}
    for q in QUANTITIES:
        ok_q = valid[q] if isinstance(valid, dict) else valid
        v = np.array([e.values[q] for e in est])
        if consider is not None:
            s = np.array([combine(e.sigmas, consider.at(e.values["theta"]))[q] for e in est])
        else:
            s = np.array([e.sigmas[q] for e in est])
        err = v - np.interp(te, truth["t"], truth[q])
        ok = ok_q & np.isfinite(err) & np.isfinite(s)
        if not ok.any():
            out[q] = {"rmse": math.nan, "coverage": math.nan, "sigma_ratio": math.nan, "valid": 0.0}
            continue
        e, sg = err[ok], s[ok]
        out[q] = {"rmse": float(np.sqrt(np.mean(e**2))), "coverage": float(np.mean(np.abs(e) <= 2.0 * sg)),
                  "sigma_ratio": float(np.median(sg / np.maximum(np.abs(e), 1e-300))),
                  "valid": float(np.mean(ok))}
    return out


#: injected effects on the SEA side of the lever (the member between the lever and the swingarm):
#: they change the lever's balance, so the actuator force (and, for the pin gap, the lever angle)
#: of the truth must be read from the physical member, not from the nominal elements
SEA_SIDE_EFFECTS = ("backlash", "compliance")


def physical_truth(case: Case, rec, cfg: VertexConfig | None = None) -> dict[str, np.ndarray]:
    """The recording's truth with the lever's physical actuator force and lever angle.

    :func:`..synthetic.truth_of` reads the actuator force from the *nominal* SEA-side elements
    (``-Q_SEA / (dd/dtheta)``) and phi from the nominal loop closure at the drive's length. With
    an injected SEA-side effect neither is what the real lever does:

    - ``compliance`` (progressive bushing): the member carries the progressive force, so the lever
      balance, and the actuator force, include the injected element's generalized force;
    - ``backlash`` (pin gap): the pin bears on one end of its slot, at ``d +- gap/2``, or the
      lever floats at the member's zero-force pose while that pose lies inside the slot (member
      and actuator force zero). Phi and the actuator force are those of that effective pose.

    Other truths are returned unchanged (a copy). Vectorised over the samples."""
    truth = dict(rec.truth)
    if case.truth not in SEA_SIDE_EFFECTS:
        return truth
    cfg = cfg or load_config()
    model, _ = truth_model(cfg, case.truth, case.corner)
    inj = next(e for e in model.elements if isinstance(e, injected.Injected))
    t, th, thd, d = (np.asarray(truth[k], float) for k in ("t", "theta", "theta_dot", "d"))
    dd = np.gradient(d, t)
    k = model.snapshot(th, thd, d, dd, 0.0, 0.0)
    if case.truth == "compliance":
        q_sea = -truth["actuator_force"] * k.act_dtheta           # the nominal SEA-side elements
        truth["actuator_force"] = -(q_sea + inj.generalized_force(k)) / k.act_dtheta
        return truth
    h = 0.5 * inj.gap
    nominal = inj._model
    sea = inj._sea

    def side(x):
        ke = nominal.snapshot(th, thd, d + x, dd, 0.0, 0.0)
        q = sum((e.generalized_force(ke) for e in sea), np.zeros_like(th))
        return ke, q, nominal.element_forces(ke)["member_force"]
    k_lo, q_lo, f_lo = side(-h * np.ones_like(th))
    k_hi, q_hi, f_hi = side(h * np.ones_like(th))
    slack = np.sign(f_lo) != np.sign(f_hi)
    lo = np.abs(f_lo) < np.abs(f_hi)
    # floating: the member's zero-force pose inside the slot (linear in the slot's width)
    w = np.where(slack, f_lo / np.where(f_lo != f_hi, f_lo - f_hi, 1.0), 0.0)
    k_0, _, _ = side(-h + 2.0 * h * np.clip(w, 0.0, 1.0))
    truth["phi"] = np.where(slack, k_0.phi, np.where(lo, k_lo.phi, k_hi.phi))
    q = np.where(slack, 0.0, np.where(lo, q_lo, q_hi))
    arm = np.where(lo, k_lo.act_dtheta, k_hi.act_dtheta)
    truth["actuator_force"] = np.where(slack, 0.0, -q / arm)
    return truth


def recording(case: Case, cfg: VertexConfig | None = None, cache: str | None = None):
    """The case's SYNTHETIC recording (deterministic in the case). ``cache``: a directory where
    recordings are kept as pickles, keyed by the case (the simulation of an injected effect
    takes 25-60 s; a cached recording is the same data). Only the bundled configuration is
    cached (``cfg`` None)."""
    path = None
    if cache and cfg is None:
        import os
        import pickle
        os.makedirs(cache, exist_ok=True)
        path = os.path.join(cache, f"{case.truth}_{case.scenario}_{case.corner}_{case.seed}.pkl")
        if os.path.exists(path):
            with open(path, "rb") as fh:
                return pickle.load(fh)
    cfg = cfg or load_config()
    truth, sensors = truth_model(cfg, case.truth, case.corner)
    rec = record(truth, scenario(truth, case.scenario, case.seed), sensors, seed=1000 * case.seed + 17)
    if path is not None:
        import os
        import pickle
        with open(path + ".tmp", "wb") as fh:
            pickle.dump(rec, fh)
        os.replace(path + ".tmp", path)
    return rec


#: the outputs the learned member rate corrects (the load cell measures the member force itself)
RATE_CORRECTED = ("phi", "go_force", "actuator_force", "wheel_load", "actuator_offset")


def learned_rate(model: CornerModel, rec, est: list, settings: MemberRateSettings, pipe: CornerPipeline,
                 lag: float | None = None) -> tuple[list, np.ndarray]:
    """The estimates of a load-cell corner corrected by the member rate learned online
    (:mod:`..estimation.member_rate`), causally: the estimate at t uses the load-cell samples
    whose drive length was known by t (t_i + lag <= t), each with the encoder's angle at its time
    (the last sample the glitch filter passed: ``pipe`` ran with ``log=True``; not the filter's
    angle, which a wrong member rate drags during an impulse) and the lag-compensated drive
    report. Returns the corrected estimates and, per estimate, whether the linear member was
    rejected by its residuals then (``misfit``)."""
    from dataclasses import replace as _replace
    lag = EstimatorSettings().actuator_lag if lag is None else lag
    mr = MemberRate(model, settings)
    passed = {float(t) for t, o in pipe.encoder_log if o != "rejected:glitch"}
    keep = np.array([float(t) in passed for t in rec.encoder_t], bool)
    te, th = np.asarray(rec.encoder_t, float)[keep], np.asarray(rec.encoder_theta, float)[keep]
    table = ConsiderTable.build(model, ConsiderSettings(parameters=("sea.bushing_rate",)))
    c = table.contributions["sea.bushing_rate"]
    u_ref = 1.0 / (1.0 + ConsiderSettings().bushing_rate_rel) - 1.0
    idx = [CONSIDER_OUTPUTS.index(q) for q in RATE_CORRECTED]
    lt = np.asarray(rec.load_cell_t, float)
    lf = np.asarray(rec.load_cell_force, float)
    d_in = np.interp(lt + lag, rec.actuator_t, rec.actuator_d)
    v_in = np.interp(lt + lag, rec.actuator_t, rec.actuator_velocity)
    j = 0
    out, misfit = [], np.zeros(len(est), bool)
    for n, e in enumerate(est):
        while j < lt.size and lt[j] + lag <= e.t:
            k = int(np.searchsorted(te, lt[j], side="right")) - 1
            if k >= 0:
                mr.push(lt[j], lf[j], th[k], d_in[j], v_in[j])
            j += 1
        u, su = mr.estimate()
        misfit[n] = mr.misfit
        row = [float(np.interp(e.values["theta"], table.theta, c[:, i])) / u_ref for i in idx]
        values, sigmas = dict(e.values), dict(e.sigmas)
        for q, g in zip(RATE_CORRECTED, row):
            # the offset is learned against the quasi-static length: b = d_in - d, so it moves
            # against the table's length
            values[q] = values[q] + (-g if q == "actuator_offset" else g) * u
            sigmas[q] = float(math.hypot(sigmas[q], g * su))
        out.append(_replace(e, values=values, sigmas=sigmas))
    return out, misfit


def vehicle_settings(h: Honesty, corner_has_load_cell: bool, base=None):
    """The :class:`~..estimation.vehicle_estimator.VehicleSettings` of the estimator under test:
    ``base`` (default: what ships, the node's default parameters) with the honesty options of
    ``h`` set, every one of them explicitly (so a default does not leak into "before")."""
    from dataclasses import replace as _replace

    from ..estimation.vehicle_estimator import VehicleSettings
    if base is None:            # the node's default parameters are VehicleSettings() (a tested identity)
        base = VehicleSettings()
    cs = h.consider_settings
    if h.consider_unmeasured and not corner_has_load_cell:
        cs = _replace(cs, parameters=tuple(dict.fromkeys(cs.parameters + h.consider_unmeasured)))
    pipe = _replace(base.pipeline, monitor=h.monitor_settings if h.monitor else None,
                    estimator=_replace(base.pipeline.estimator, pin_gap=h.pin_gap))
    return _replace(base, pipeline=pipe, consider=cs if h.consider else None, member_rate=h.member_rate)


#: the frame entries the matrix scores: quantity -> topic
_TOPIC_OF = {"phi": "estimates", "actuator_offset": "estimates", "theta": "estimates",
             "see_force": "forces", "actuator_force": "forces", "wheel_load": "forces", "go_force": "forces"}
_T0_NS = 1_700_000_000 * 10**9


@dataclass
class FrameSample:
    """One frame of one corner, as the matrix reads it: time, values, one-sigma values and the
    validity of each quantity."""

    t: float
    values: dict[str, float]
    sigmas: dict[str, float]
    valid: dict[str, bool]


def run_frames(cfg: VertexConfig, corner: str, rec, settings, backend: str | None = None):
    """The recording of one corner through the rover's estimator (:class:`~..estimation.
    vehicle_estimator.VehicleEstimator`, the live node's and the replay's code path) as the node
    receives it (the drive's report, the load cell, then the encoder at each time); one
    :class:`FrameSample` per swingarm message from the first whose angle is valid (before it the
    filter has no estimate yet), read from the frames it published. Returns the samples and the
    estimator, whose ``first_misfit`` is the time [s] of the first frame in which its learned
    member rate rejected the linear member (NaN: never)."""
    from ..estimation.vehicle_estimator import VehicleEstimator
    ve = VehicleEstimator(cfg, settings, corners=[corner], backend=backend)
    names = [corner]
    idx = None
    out = []
    lc = rec.load_cell_force
    mr = ve._member_rate.get(corner)
    ve.first_misfit = math.nan
    for t, kind, i in recording_events(rec):
        st = _T0_NS + int(round(float(t) * 1e9))
        if kind == ACTUATOR:
            ve.actuator(st, names, [float(rec.actuator_d[i])], [float(rec.actuator_velocity[i])])
        elif kind == LOAD_CELL:
            ve.load_cell(corner, st, float(lc[i]))
        else:
            fr = ve.swingarm(st, names, [float(rec.encoder_theta[i])], [float(rec.encoder_velocity[i])])
            if not fr:
                continue
            if idx is None:
                pos = {f.topic: k for k, f in enumerate(fr)}
                idx = {q: (pos[tp], fr[pos[tp]].names.index(f"{corner}/{q}")) for q, tp in _TOPIC_OF.items()}
            if not out and not fr[idx["theta"][0]].valid[idx["theta"][1]]:
                continue                # no estimate yet (the filter starts): not an output to score
            if mr is not None and ve.first_misfit != ve.first_misfit and mr.rate.state()[2]:
                ve.first_misfit = (st - _T0_NS) * 1e-9
            out.append(FrameSample((st - _T0_NS) * 1e-9,
                                   {q: fr[a].values[b] for q, (a, b) in idx.items()},
                                   {q: fr[a].sigmas[b] for q, (a, b) in idx.items()},
                                   {q: fr[a].valid[b] for q, (a, b) in idx.items()}))
    return out, ve


def run_case(case: Case, honesty: Honesty | tuple[Honesty, ...] = Honesty(), cfg: VertexConfig | None = None,
             cache: str | None = None) -> CaseResult | list[CaseResult]:
    """One case; with a tuple of :class:`Honesty` variants, one result per variant from the
    same recording (the simulation is the expensive part; ``cache``: :func:`recording`).

    Each variant runs the rover's estimator on the recording and is scored on the frames it
    publishes (:func:`run_frames`): what the node and the replay would output, with every
    mechanism applied where it ships (the consider term, the learned member rate, the offset's
    quantisation floor, the monitor's degradation, the nowcast to the message's stamp)."""
    variants = honesty if isinstance(honesty, tuple) else (honesty,)
    rec = recording(case, cfg, cache)
    cfg = cfg or load_config()
    nominal = CornerModel(cfg.corner(case.corner))
    truth = physical_truth(case, rec, cfg)
    out, seen = [], {}
    for h in variants:
        key = repr(h)
        if key in seen:                  # the same estimator twice (e.g. "after" is what ships)
            out.append(seen[key])
            continue
        frames, ve = run_frames(cfg, case.corner, rec, vehicle_settings(h, bool(nominal.params.load_cell)))
        valid = {q: np.array([f.valid[q] for f in frames], bool) for q in QUANTITIES}
        mon = ve.pipelines[case.corner].monitor
        out.append(CaseResult(case, evaluate(frames, truth, valid),
                              mon.alarms if mon is not None else 0,
                              mon.first_alarm if mon is not None else math.nan, ve.first_misfit))
        seen[key] = out[-1]
    return out if isinstance(honesty, tuple) else out[0]


def shipped() -> Honesty:
    """The honesty options of the estimator as it ships: the node's default parameters."""
    from ..estimation.vehicle_estimator import VehicleSettings
    v = VehicleSettings()       # = the node's default parameters (test_parameter_file_is_the_node_defaults...)
    return Honesty(consider=v.consider is not None, monitor=v.pipeline.monitor is not None,
                   consider_settings=v.consider or ConsiderSettings(),
                   monitor_settings=v.pipeline.monitor or MonitorSettings(),
                   pin_gap=v.pipeline.estimator.pin_gap, member_rate=v.member_rate)


def run_case_harness(case: Case, honesty: Honesty | tuple[Honesty, ...] = Honesty(), cfg: VertexConfig | None = None,
                     cache: str | None = None) -> CaseResult | list[CaseResult]:
    """The matrix's earlier scoring, kept to compare against :func:`run_case`: the corner
    pipeline's posterior estimates (at each released encoder sample, not nowcast to the stamp),
    the consider term and the learned member rate (:func:`learned_rate`) applied here by the
    harness, and neither the offset's quantisation floor nor per-entry validity."""
    variants = honesty if isinstance(honesty, tuple) else (honesty,)
    rec = recording(case, cfg, cache)
    cfg = cfg or load_config()
    nominal = CornerModel(cfg.corner(case.corner))
    truth = physical_truth(case, rec, cfg)
    out, runs = [], {}
    for h in variants:
        key = (h.monitor_settings if h.monitor else None, h.pin_gap)
        if key not in runs:
            runs[key] = run_recording(nominal, rec, PipelineSettings(monitor=key[0],
                                                                     estimator=EstimatorSettings(pin_gap=h.pin_gap)),
                                      log=True)
        est, pipe = runs[key]
        valid = np.array([e.valid for e in est], bool)
        cs = h.consider_settings
        if h.consider_unmeasured and not nominal.params.load_cell:
            from dataclasses import replace as _replace
            cs = _replace(cs, parameters=tuple(dict.fromkeys(cs.parameters + h.consider_unmeasured)))
        if h.member_rate is not None and nominal.params.load_cell:
            est, misfit = learned_rate(nominal, rec, est, h.member_rate, pipe)
            valid &= ~misfit
            from dataclasses import replace as _replace   # the rate is carried by the estimate now
            cs = _replace(cs, parameters=tuple(q for q in cs.parameters if q != "sea.bushing_rate"))
        table = ConsiderTable.build(nominal, cs) if h.consider and cs.parameters else None
        mon = pipe.monitor if h.monitor else None
        out.append(CaseResult(case, evaluate(est, truth, valid, table),
                              mon.alarms if mon is not None else 0,
                              mon.first_alarm if mon is not None else math.nan))
    return out if isinstance(honesty, tuple) else out[0]


def cases(truths=TRUTHS, scenarios=SCENARIOS, corners=CORNER_NAMES, seed: int = 0) -> list[Case]:
    return [Case(t, s, c, seed) for t in truths for s in scenarios for c in corners]


def _job(args):
    case, honesty, cache = args
    return run_case(case, honesty, cache=cache)


def run_matrix(case_list: list[Case], honesty: Honesty | tuple[Honesty, ...] = Honesty(), workers: int = 2,
               cache: str | None = None) -> list:
    """Every case (in a process pool); per case a result, or a list per variant."""
    jobs = [(c, honesty, cache) for c in case_list]
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            return list(ex.map(_job, jobs))
    return [_job(j) for j in jobs]


def summary(results: list[CaseResult], quantities=HEADLINE) -> dict[str, float]:
    """``coverage_min``: the worst coverage over cases and quantities that have valid samples;
    ``coverage_max``; ``sigma_ratio_median``: the median over cases and quantities; the share
    of (case, quantity) pairs in the 85-99 % coverage band; the mean share valid;
    ``cases_sigma_ratio_le_3``: the share of cases whose median over quantities is at most 3."""
    cov, ratio, valid = [], [], []
    for r in results:
        for q in quantities:
            m = r.metrics[q]
            valid.append(m["valid"])
            if m["valid"] > 0 and np.isfinite(m["coverage"]):
                cov.append(m["coverage"])
                ratio.append(m["sigma_ratio"])
    cov_a = np.array(cov)
    per_case = [np.median([r.metrics[q]["sigma_ratio"] for q in quantities if r.metrics[q]["valid"] > 0])
                for r in results if any(r.metrics[q]["valid"] > 0 for q in quantities)]
    return {"cases": len(results), "coverage_min": float(cov_a.min()) if cov else math.nan,
            "cases_sigma_ratio_le_3": float(np.mean(np.array(per_case) <= 3.0)) if per_case else math.nan,
            "coverage_max": float(cov_a.max()) if cov else math.nan,
            "in_band": float(np.mean((cov_a >= 0.85) & (cov_a <= 0.99))) if cov else math.nan,
            "sigma_ratio_median": float(np.median(ratio)) if ratio else math.nan,
            "valid_mean": float(np.mean(valid)) if valid else math.nan}


def markdown(results: list[CaseResult], quantities=QUANTITIES) -> str:
    """The matrix as a markdown table: per case, per quantity ``coverage % / sigma ratio``
    (RMSE in SI) and the share valid where below 100 %."""
    head = "| truth | scenario | corner | " + " | ".join(quantities) + " | alarms |"
    lines = [head, "|" + "---|" * (len(quantities) + 4)]
    for r in results:
        cells = []
        for q in quantities:
            m = r.metrics[q]
            if m["valid"] == 0:
                cells.append("invalid")
                continue
            v = "" if m["valid"] >= 0.995 else f", {100 * m['valid']:.0f} % valid"
            cells.append(f"{100 * m['coverage']:.0f} % / {m['sigma_ratio']:.1f} ({m['rmse']:.3g}{v})")
        c = r.case
        lines.append(f"| {c.truth} | {c.scenario} | {c.corner} | " + " | ".join(cells) + f" | {r.alarms} |")
    return "\n".join(lines)


#: injected effects with internal states (friction, stiction), which a filter's model cannot carry
STATEFUL = ("friction", "stiction")


def _loglik(model: CornerModel, rec, t_max: float) -> np.ndarray:
    """Per accepted encoder and load-cell update of the nominal pipeline's filter on ``model``
    (numpy back-end, which runs any model): (t, NIS, S)."""
    pipe = CornerPipeline(model, PipelineSettings(), backend="numpy")
    est = pipe.estimator
    rows: list[tuple[float, float, float]] = []
    for name in ("add_encoder", "add_load_cell"):
        f = getattr(est, name)
        stream = "encoder" if name == "add_encoder" else "load_cell"

        def wrapped(t, *a, _f=f, _s=stream):
            used = _f(t, *a)
            if used:
                rows.append((t, est.last_nis.get(_s, math.nan), float(np.ravel(est.ufilter.S)[0])))
            return used
        setattr(est, name, wrapped)
    feed_recording(pipe, rec, t_max)
    return np.array(rows, float).reshape(-1, 3)


def oracle_log_lr(case: Case, t_max: float | None = None, cache: str | None = None) -> dict[str, float]:
    """What the best possible test could see: the log-likelihood ratio of the case's sensor data
    under a filter that runs the truth's own model against the nominal filter, over the first
    ``t_max`` s (default: 10 s after the excitation). By the Neyman-Pearson lemma no test of the
    nominal filter's innovations, knowing the effect exactly, can do better; a log LR of a few
    units cannot be told from chance at one false alarm per hour (about 36 000 evaluations, so a
    threshold near log(36 000) = 10.5). Only effects a filter's model can carry: stateless
    injected effects and the parameter perturbations (not the actuator lag)."""
    if case.truth in STATEFUL or case.truth in LAGS or case.truth == "clean":
        raise ValueError(f"no filter model carries the truth {case.truth!r}")
    cfg = load_config()
    rec = recording(case, cache=cache)
    if t_max is None:
        t_max = {"impulse": 8.0, "sweep": 10.0}[case.scenario.split("_")[0]]
    truth, _ = truth_model(cfg, case.truth, case.corner)
    nominal = _loglik(CornerModel(cfg.corner(case.corner)), rec, t_max)
    oracle = _loglik(truth, rec, t_max)

    def ll(a: np.ndarray) -> float:
        ok = np.isfinite(a[:, 1]) & np.isfinite(a[:, 2]) & (a[:, 2] > 0)
        return float(-0.5 * np.sum(a[ok, 1] + np.log(2.0 * np.pi * a[ok, 2])))
    return {"log_lr": ll(oracle) - ll(nominal), "updates_nominal": float(len(nominal)),
            "updates_oracle": float(len(oracle)), "t_max": float(t_max)}
