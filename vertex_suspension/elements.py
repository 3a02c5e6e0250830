"""Stable import path ``vertex_suspension.elements`` for users' plugins (the documented contract).

The code lives in :mod:`vertex_suspension.model.elements`; this name is that very module (one object,
so classes compare identical whichever path imported them).
"""
import sys

from .model import elements as _impl

sys.modules[__name__] = _impl
