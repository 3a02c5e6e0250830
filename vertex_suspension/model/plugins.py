"""User plugins: a candidate (or simulated) effect of the user's own, as a force element.

Contract (used by ``vertex-suspension diagnose --plugin`` and ``simulate --plugin``):

* ``load_class("package.module:ClassName")`` imports the module and returns the class; it must
  be a subclass of :class:`vertex_suspension.model.elements.ForceElement`.
* The class is constructed as ``Class(corner_params, **params)``: ``corner_params`` is the
  corner's :class:`~vertex_suspension.model.params.CornerParams` (SI), ``params`` are floats - or
  numpy arrays, because the diagnosis evaluates many parameter sets at once, so the law must
  broadcast (use ``np.where``, not ``if``).
* ``generalized_force(k)`` returns the torque on the swingarm angle [N m, positive = up] for
  a :class:`~vertex_suspension.model.elements.Snapshot` ``k``; ``potential`` and ``forces`` are
  optional (``forces`` may report ``member_force`` when the element changes the SEE/load-cell
  law, so the simulated load cell reads it).
* For fitting, the class declares ``parameters = {name: (null, lower, upper)}``: ``null`` is
  the value at which the effect vanishes (the fit starts there and the nominal model is the
  null), ``lower``/``upper`` the bounds, all SI. Optional: ``units`` ({name: text}),
  ``description`` (one line for the report), ``event_parameters`` (same form, one value per
  impulse run, re-fitted on held-out runs like the excitation) and ``needs_onset = True``
  (the constructor then also gets ``onset=``, the run's impulse start time [s]).

See ``docs/diagnosis.md`` for a worked example.
"""
from __future__ import annotations

import importlib
import math
from typing import Any, Mapping

from .elements import ForceElement


class PluginError(ValueError):
    """A plugin specification that cannot be loaded or does not meet the contract."""


def load_class(spec: str) -> type:
    """Import ``module:Class`` and check it is a ForceElement subclass."""
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise PluginError(f"plugin {spec!r}: expected 'module:Class'")
    mod_name, cls_name = spec.split(":")
    if not mod_name or not cls_name:
        raise PluginError(f"plugin {spec!r}: expected 'module:Class'")
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as exc:
        raise PluginError(f"plugin {spec!r}: cannot import module {mod_name!r}: {exc}") from exc
    try:
        cls = getattr(mod, cls_name)
    except AttributeError:
        raise PluginError(f"plugin {spec!r}: module {mod_name!r} has no attribute {cls_name!r}") from None
    if not isinstance(cls, type) or not issubclass(cls, ForceElement):
        raise PluginError(f"plugin {spec!r}: {cls_name} is not a subclass of "
                          "vertex_suspension.model.elements.ForceElement")
    return cls


def fit_parameters(cls: type) -> dict[str, tuple[float, float, float]]:
    """The ``parameters`` declaration of a class to be fitted, checked: {name: (null, lo, hi)}."""
    params: Any = getattr(cls, "parameters", None)
    if not isinstance(params, Mapping) or not params and not getattr(cls, "event_parameters", None):
        raise PluginError(f"{cls.__name__}: a fitted plugin must declare "
                          "parameters = {name: (null, lower, upper)}")
    out: dict[str, tuple[float, float, float]] = {}
    for group in (params, getattr(cls, "event_parameters", {}) or {}):
        for name, spec in group.items():
            try:
                null, lo, hi = (float(x) for x in spec)
            except (TypeError, ValueError):
                raise PluginError(f"{cls.__name__}.parameters[{name!r}]: expected (null, lower, upper)") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi and lo <= null <= hi):
                raise PluginError(f"{cls.__name__}.parameters[{name!r}]: need lower < upper and "
                                  f"lower <= null <= upper, got {spec!r}")
            out[name] = (null, lo, hi)
    return out
