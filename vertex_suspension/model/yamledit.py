"""Rewrite values in a commented YAML file in place, keeping its comments and layout."""
from __future__ import annotations

import re
from typing import Any, Mapping


def _fmt(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(round(v, 6))
    return str(v)


def update_values(text: str, values: Mapping[str, Mapping[str, Any]]) -> str:
    """Replace ``section: key: value`` entries of ``text`` with ``values[section][key]``."""
    out, section = [], None
    for line in text.splitlines(keepends=True):
        m = re.match(r"^([A-Za-z_]+):\s*(#.*)?$", line)
        if m:
            section = m.group(1)
        km = re.match(r"^(\s+)([A-Za-z_]+):([ \t]*)([^#\n]*?)([ \t]*)(#.*)?(\n?)$", line)
        if km and section in values and km.group(2) in values[section]:
            indent, key, sp, _, sp2, comment, nl = km.groups()
            new = f"{indent}{key}:{sp or ' '}{_fmt(values[section][key])}"
            if comment:
                new += (sp2 or "  ") + comment
            line = new + (nl or "")
        out.append(line)
    return "".join(out)
