"""Packages whose public names load on first use (PEP 562).

A package ``__init__`` that imports every public name up front makes importing any of
its light modules (a config dataclass) pay for torch, TorchRL and ManiSkill. With
:func:`lazy_exports` the package lists where each name lives, and a name's module is
imported the first time the name is read: ``from torchrl_wamopd.trainers import
OPDTrainer`` works as before, while ``torchrl_wamopd.trainers.config`` imports without
torch (which is what keeps ``wamopd --help`` fast).

Examples:
    >>> import sys, types
    >>> pkg = types.ModuleType("demo_pkg")
    >>> sys.modules["demo_pkg"] = pkg
    >>> lazy_exports("demo_pkg", {"json": ("dumps",)})
    >>> "dumps" in vars(pkg), pkg.dumps([1]), "dumps" in vars(pkg)
    (False, '[1]', True)
    >>> del sys.modules["demo_pkg"]
"""

from __future__ import annotations

import importlib
import sys
import types
from collections.abc import Iterable, Mapping

__all__ = ["lazy_exports"]


class _LazyPackage(types.ModuleType):
    """A package module that imports an exported name's module on first access."""

    _lazy_names: dict[str, str]

    def __getattr__(self, name: str):
        module = self.__dict__.get("_lazy_names", {}).get(name)
        if module is None:
            raise AttributeError(f"module {self.__name__!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        self.__dict__[name] = value  # later reads are plain attribute reads
        return value

    def __setattr__(self, name: str, value) -> None:
        # Importing a submodule binds it on its package. Where an exported name is also
        # a submodule's name (``trainers.release`` is a function and a module), the
        # package keeps the exported object, as an eager ``from ... import`` left it.
        if (
            isinstance(value, types.ModuleType)
            and name in self.__dict__.get("_lazy_names", {})
            and value.__name__ == f"{self.__name__}.{name}"
        ):
            return
        super().__setattr__(name, value)

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | set(self.__dict__.get("_lazy_names", {})))


def lazy_exports(package: str, exports: Mapping[str, Iterable[str]]) -> None:
    """Make ``package`` import each exported name from its module on first access.

    Args:
        package: the package's ``__name__`` (call this from its ``__init__``).
        exports: module path -> the public names it defines.
    """
    module = sys.modules[package]
    names = {name: path for path, group in exports.items() for name in group}
    module.__class__ = _LazyPackage
    module.__dict__["_lazy_names"] = names
