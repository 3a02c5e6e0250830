"""The text table of ``vertex-suspension landmarks``."""
from __future__ import annotations

from typing import Any

from .compute import table


def render(v: dict[str, Any]) -> str:
    rows = table(v)
    head = (f"VERTEX corner {v['corner'].upper()} ({'load cell' if v['load_cell'] else 'SEE'} fitted), "
            f"planet_g = {v['planet_g']}")
    lines = [head, "", f"{'id':4} {'quantity':52} {'model':>26} {'published':>22}  {'tol':12} ok"]
    for r in rows:
        lines.append(f"{r.id:4} {r.quantity:52} {str(r.model):>26} {str(r.published):>22}  {r.tolerance:12} "
                     f"{'yes' if r.ok else 'NO'}")
    return "\n".join(lines)
