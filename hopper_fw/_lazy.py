"""Import-on-use for the stage packages, so each command imports only what it runs."""

from __future__ import annotations

import importlib


def lazy_getattr(package: str, where: dict[str, str]):
    """A module ``__getattr__`` that imports ``package.<where[name]>`` on first use of ``name``."""

    def __getattr__(name: str):  # noqa: N807 - the module hook PEP 562 names
        if name in where:
            return getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
