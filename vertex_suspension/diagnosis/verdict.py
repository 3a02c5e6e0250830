"""Is there a gap, per channel, and is it explained? Decided on the nominal model's residuals
before any candidate is fitted, and again on the final model's.

Two channels: ``sweep`` (quasi-static: the load-cell force of a height sweep) and ``impulse``
(dynamic: the swingarm angle after an impulse). Each channel is tested on the training and on
the held-out data separately, never pooled: the squared standardised residuals of each block,
scaled by the block's share of effectively independent samples (``fit.independent_share``,
from the residual under test), are tested against chi-square with that many effective samples.
A channel has a **significant gap** when that test rejects at 1 % (Bonferroni over the tests
made) *and* its gap (the RMS excess over the noise, noise units) is at least ``MIN_GAP``: the
diagnosis model's own resolution is part of the noise, and a gap below a few tenths of the
noise is below what any candidate could be scored on.

Verdicts (``report.json`` ``verdict``):

* ``no_gap`` - no channel has a significant gap on the training or the held-out data;
* ``explained`` - effects were selected, and every channel that had a significant gap has none
  left with them - not significant, at most ``EXPLAINED_GAP`` noise units, or reduced by at
  least ``EXPLAINED_SHARE`` - on the held-out data where they hold the channel, otherwise on
  the training data, which is then said;
* ``unexplained`` - a significant gap remains in some channel (or nothing was selected): the
  report says where (channels, regions) and what share the best candidates remove.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy import stats

from .fit import independent_share

CHANNELS = ("sweep", "impulse", "drive")
ALPHA = 0.01
MIN_GAP = 0.3               #: noise units: smaller gaps are not called significant
EXPLAINED_GAP = 0.5         #: noise units: a remaining gap this small counts as explained
EXPLAINED_SHARE = 0.9       #: ... and so does one of which the selection removed this share
NO_GAP, EXPLAINED, UNEXPLAINED = "no_gap", "explained", "unexplained"


def channel_of(kind: str) -> str:
    return kind if kind in ("sweep", "drive") else "impulse"


def split_channels(ev, blocks: Sequence[np.ndarray]) -> dict[str, list[np.ndarray]]:
    """The residual blocks of each channel present in ``ev``'s data."""
    out: dict[str, list[np.ndarray]] = {}
    for (kind, _), b in zip(ev.blocks(), blocks):
        out.setdefault(channel_of(kind), []).append(np.asarray(b, float))
    return out


def channel_test(blocks: Sequence[np.ndarray], n_tests: int = 4) -> dict:
    """Gap and significance of one channel's residual blocks (standardised)."""
    z = np.concatenate([np.asarray(b, float) for b in blocks]) if blocks else np.zeros(0)
    if z.size == 0 or not np.all(np.isfinite(z)):
        return {"n": int(z.size), "gap": None, "significant": False, "p_value": None, "n_eff": 0.0,
                "standardised_rmse": None}
    f = np.array([independent_share(b) for b in blocks])
    n = np.array([b.size for b in blocks], float)
    chi2 = float(np.sum(f * np.array([float(np.dot(b, b)) for b in blocks])))
    n_eff = float(max(np.sum(f * n), 1.0))
    p = float(stats.chi2.sf(chi2, n_eff))
    ms = float(np.mean(z**2))
    gap = float(np.sqrt(max(ms - 1.0, 0.0)))
    return {"n": int(z.size), "n_eff": n_eff, "gap": gap, "standardised_rmse": float(np.sqrt(ms)),
            "p_value": p, "significant": bool(p < ALPHA / max(n_tests, 1) and gap >= MIN_GAP)}


def channel_tests(ev_train, train_blocks, ev_hold, hold_blocks) -> dict[str, dict[str, dict | None]]:
    """{channel: {"train": test or None, "holdout": test or None}}."""
    tr, ho = split_channels(ev_train, train_blocks), split_channels(ev_hold, hold_blocks)
    n_tests = len(tr) + len(ho)
    return {ch: {"train": channel_test(tr[ch], n_tests) if ch in tr else None,
                 "holdout": channel_test(ho[ch], n_tests) if ch in ho else None}
            for ch in CHANNELS if ch in tr or ch in ho}


def significant_channels(tests: dict) -> list[str]:
    return [ch for ch, t in tests.items() if any(x is not None and x["significant"] for x in t.values())]


def _reduction(before: dict | None, after: dict | None) -> float | None:
    if not before or not after or before["gap"] in (None, 0.0) or after["gap"] is None:
        return None
    return float(1.0 - after["gap"] / before["gap"])


def decide(before: dict, after: dict | None, selected: Sequence[str]) -> dict:
    """The verdict from the per-channel tests of the nominal model (``before``) and of the
    final model (``after``, None when nothing was selected)."""
    sig = significant_channels(before)
    per: dict[str, dict] = {}
    for ch in sig:
        b = before[ch]
        a = after.get(ch) if after else None
        split = "holdout" if b["holdout"] is not None else "train"
        bt, at = b[split], (a[split] if a else None)
        red = _reduction(bt, at)
        if at is None:
            ok = False
        else:
            ok = (not at["significant"]) or (at["gap"] is not None and at["gap"] <= EXPLAINED_GAP) \
                or (red is not None and red >= EXPLAINED_SHARE)
        per[ch] = {"scored_on": split, "gap_before": bt["gap"], "gap_after": at["gap"] if at else bt["gap"],
                   "reduction": red if red is not None else 0.0, "explained": bool(ok),
                   "note": None if split == "holdout" else
                   f"the held-out data hold no {ch} channel: this channel is scored on the training data only"}
    if not sig:
        verdict = NO_GAP
    elif selected and all(v["explained"] for v in per.values()):
        verdict = EXPLAINED
    else:
        verdict = UNEXPLAINED
    return {"verdict": verdict, "significant_channels": sig, "channels": per}


def text(verdict: str, selected: Sequence[str], unexplained: Sequence[str] = ()) -> str:
    if verdict == NO_GAP:
        return "no significant gap"
    if verdict == EXPLAINED:
        return "gap explained by " + " + ".join(selected)
    where = f" in the {' and '.join(unexplained)} channel(s)" if unexplained else ""
    return ("significant gap, not explained" + where
            + (f" (best explanation: {' + '.join(selected)})" if selected else ""))
