"""An on-disk cache of derived data that never changes between runs (e.g. a UV layout's texel
raster): built by the first process that needs it, read by every later one, so a fresh process
runs as fast as a warm one.

Where: ``$WORKBENCH_CACHE_DIR`` if set (``off`` or an empty value disables the cache), else
``$XDG_CACHE_HOME/workbench``, else ``~/.cache/workbench``. Entries are ``.npz`` files named by a
kind and a key the caller derives from everything the data depends on (its inputs' bytes and a
version of the code that makes it), so a stale entry is never read: it is simply not found. A
cache that cannot be written (read-only home, full disk) or an unreadable entry only costs the
recomputation; it never fails a run.
"""
from __future__ import annotations

import logging
import os
import re
import tempfile
import zipfile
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
    return root / kind / f"{key}.npz"


def load(kind: str, key: str) -> dict | None:
    """The arrays stored under (kind, key), or None (not cached, cache off, unreadable entry)."""
    path = _path(kind, key)
    if path is None or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        log.debug("cache: ignoring unreadable %s (%s)", path, exc)
        return None


def save(kind: str, key: str, arrays: dict) -> None:
    """Store ``arrays`` (name -> ndarray) under (kind, key); silently skipped when it cannot be written."""
    path = _path(kind, key)
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError as exc:
        log.debug("cache: could not write %s (%s)", path, exc)
