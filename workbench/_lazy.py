"""Lazy public names for the subpackages (private).

Each subpackage's ``__init__`` lists its public names and the module each lives in; importing
the subpackage stays cheap (no Open3D, OpenCV or pymeshlab until a name is used).
"""
from __future__ import annotations

import importlib


def lazy_exports(package: str, exports: dict, namespace: dict):
    """``(__getattr__, __dir__)`` for a package whose ``exports`` map name -> submodule."""

    def __getattr__(name: str):
        if name in exports:
            return getattr(importlib.import_module(f"{package}.{exports[name]}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
