"""The compiled-kernel caches are dropped when any kernel module's source changes (numba checks a
kernel's own file only, while a kernel holds the code of the kernels it calls from other files)."""
from __future__ import annotations

import os
import re
from pathlib import Path

import vertex_suspension
from vertex_suspension.model import fast

ROOT = Path(vertex_suspension.__file__).parent


def _setup(tmp_path: Path):
    src = tmp_path / "src"
    cache = tmp_path / "cache"
    src.mkdir()
    cache.mkdir()
    files = []
    for stem in ("fast", "fastukf"):
        f = src / f"{stem}.py"
        f.write_text(f"# {stem} v1\n")
        files.append(str(f))
    return files, cache


def _cached(cache: Path, names=("fast.acceleration-10.py311.nbi", "fast.acceleration-10.py311.1.nbc",
                                "fastukf._propagate-5.py311.nbi", "other.kernel-3.py311.nbi")):
    for n in names:
        (cache / n).write_bytes(b"x")


def test_a_changed_kernel_module_drops_the_kernels_of_every_kernel_module(tmp_path):
    files, cache = _setup(tmp_path)
    where = lambda f: str(cache)  # noqa: E731
    assert fast.refresh_kernel_caches(files, where) is False        # nothing cached yet: the stamp is written
    _cached(cache)
    assert fast.refresh_kernel_caches(files, where) is False        # unchanged sources: the caches stay
    assert len(list(cache.glob("*.nb?"))) == 4
    Path(files[0]).write_text("# fast v2\n")                          # fast.py changes: fastukf's copy is stale too
    assert fast.refresh_kernel_caches(files, where) is True
    assert sorted(p.name for p in cache.glob("*.nb?")) == ["other.kernel-3.py311.nbi"]   # not ours: kept
    _cached(cache)
    assert fast.refresh_kernel_caches(files, where) is False        # the new stamp holds


def test_an_unwritable_or_missing_cache_is_left_alone(tmp_path):
    files, _ = _setup(tmp_path)
    assert fast.refresh_kernel_caches(files, lambda f: None) is False
    assert fast.refresh_kernel_caches(files, lambda f: str(tmp_path / "absent")) is False


def test_every_module_that_defines_kernels_is_listed():
    uses = set()
    for p in ROOT.rglob("*.py"):
        text = p.read_text()
        if re.search(r"\b(_jit|twin)\(", text):
            uses.add(p.relative_to(ROOT).as_posix())
    assert uses <= set(fast.KERNEL_MODULES), uses - set(fast.KERNEL_MODULES)
    assert all((ROOT / m).is_file() for m in fast.KERNEL_MODULES)


def test_the_package_cache_is_checked_where_numba_puts_it():
    d = fast._cache_dir_for(fast.__file__)
    if d is not None and os.access(d, os.W_OK):
        assert (Path(d) / "vertex_suspension-kernels.sha256").is_file()
