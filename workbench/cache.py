"""An on-disk cache of derived data that never changes between runs (e.g. a UV layout's texel
raster): built by the first process that needs it, read by every later one, so a fresh process
runs as fast as a warm one.

Where: ``$WORKBENCH_CACHE_DIR`` if set (``off`` or an empty value disables the cache), else
``$XDG_CACHE_HOME/workbench``, else ``~/.cache/workbench``. Entries are ``.npz`` files named by a
kind and a key the caller derives from everything the data depends on (its inputs' bytes and a
version of the code that makes it), so a stale entry is never read: it is simply not found. A
cache that cannot be written (read-only home, full disk) or an unreadable entry only costs the
recomputation; it never fails a run.

An entry is a folder of ``.npy`` files, one per array, renamed into place once complete, and read
memory-mapped: a fresh process maps the page cache instead of unzipping and copying megabytes
(a 512 px template raster: ~1.5 ms instead of ~6 ms, docs/PERFORMANCE.md).
"""
from __future__ import annotations

import logging
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

log = logging.getLogger("workbench")


def cache_dir() -> Path | None:
    """The cache folder, or None when the cache is off."""
    env = os.environ.get("WORKBENCH_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "workbench"


def _path(kind: str, key: str) -> Path | None:
    root = cache_dir()
    if root is None:
        return None
    if not re.fullmatch(r"[a-z0-9_]+", kind) or not re.fullmatch(r"[A-Za-z0-9_.-]+", key):
        raise ValueError(f"cache kind and key must be plain names; got {kind!r}, {key!r}")
    return root / kind / key


def load(kind: str, key: str) -> dict | None:
    """The arrays stored under (kind, key), read-only and memory-mapped, or None (not cached,
    cache off, unreadable entry)."""
    path = _path(kind, key)
    if path is None or not path.is_dir():
        return None
    try:
        out = {p.stem: np.asarray(np.load(p, mmap_mode="r", allow_pickle=False))   # plain read-only views
               for p in sorted(path.glob("*.npy"))}
    except (OSError, ValueError, EOFError) as exc:
        log.debug("cache: ignoring unreadable %s (%s)", path, exc)
        return None
    return out or None


def save(kind: str, key: str, arrays: dict) -> None:
    """Store ``arrays`` (plain name -> ndarray) under (kind, key); silently skipped when it cannot
    be written. Another process storing the same entry at the same time keeps its copy."""
    path = _path(kind, key)
    if path is None:
        return
    if not all(re.fullmatch(r"[A-Za-z0-9_]+", name) for name in arrays):
        raise ValueError(f"cache array names must be plain names; got {sorted(arrays)}")
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = tempfile.mkdtemp(dir=path.parent, prefix=f".{key}.", suffix=".tmp")
        for name, a in arrays.items():
            np.save(os.path.join(tmp, f"{name}.npy"), np.ascontiguousarray(a), allow_pickle=False)
        os.rename(tmp, path)                 # atomic; fails when the entry already exists
        tmp = None
    except OSError as exc:
        log.debug("cache: could not write %s (%s)", path, exc)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
