"""Stable import path ``vertex_suspension.plugins`` for users' plugins (the documented contract).

The code lives in :mod:`vertex_suspension.model.plugins`; this name is that very module (one object,
so classes compare identical whichever path imported them).
"""
import sys

from .model import plugins as _impl

sys.modules[__name__] = _impl
