"""Config trees: a dataclass of a few top-level fields and nested section dataclasses.

:class:`SectionedConfig` is the mixin of :class:`~torchrl_wamopd.trainers.OPDConfig` and
:class:`~torchrl_wamopd.trainers.ReleaseConfig`. Each section is a dataclass of its own
(errors name a field as the config holds it: ``OPDConfig.optim.lr``); a section is
given as an object or as a mapping of its fields (over the section's defaults). Leaf
names are unique across a config, so the flat layout (one object of every leaf, the
layout before sections) is read too: by :meth:`~SectionedConfig.from_dict` and by the
constructor's keywords. :meth:`~SectionedConfig.to_dict` writes the nested layout with
the schema version under ``"schema"``.

Examples:
    >>> import dataclasses
    >>> @dataclasses.dataclass
    ... class Optim:
    ...     lr: float = 1.0
    ...     def __post_init__(self):
    ...         if self.lr <= 0:
    ...             raise ValueError(f"Optim.lr must be > 0, got {self.lr}")
    >>> @sectioned
    ... @dataclasses.dataclass
    ... class Cfg(SectionedConfig):
    ...     sections = {"optim": Optim}
    ...     seed: int = 0
    ...     optim: Optim = dataclasses.field(default_factory=Optim)
    ...     def __post_init__(self):
    ...         self.coerce_sections()
    >>> Cfg(lr=2.0).optim.lr, Cfg(optim={"lr": 3.0}).to_dict()
    (2.0, {'schema': 2, 'seed': 0, 'optim': {'lr': 3.0}})
    >>> Cfg.from_dict({"seed": 1, "lr": 2.0}) == Cfg(seed=1, optim=Optim(lr=2.0))
    True
    >>> Cfg(optim={"lr": -1.0})
    Traceback (most recent call last):
    ...
    ValueError: Cfg.optim.lr must be > 0, got -1.0
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

from torchrl_wamopd.utils.io import atomic_write_json, read_json

__all__ = ["SCHEMA_KEY", "JsonConfig", "SectionedConfig", "flat_view", "sectioned"]

#: The key of the schema version in a config tree's JSON form.
SCHEMA_KEY = "schema"


def flat_view(data: Mapping[str, Any]) -> dict:
    """The leaves of a stored config tree of either layout (sections merged, no schema).

    For readers of a stored dict without its class (a release card's ``release_config``);
    a config tree's leaves are never mappings themselves.

    Examples:
        >>> flat_view({"schema": 2, "seed": 0, "screening": {"max_macro_steps": 32}})
        {'seed': 0, 'max_macro_steps': 32}
        >>> flat_view({"max_macro_steps": 32})
        {'max_macro_steps': 32}
    """
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(value)
        elif key != SCHEMA_KEY:
            out[key] = value
    return out


def _jsonable(value):
    return list(value) if isinstance(value, tuple) else value


class JsonConfig:
    """Mixin for config dataclasses: JSON round-trips with errors that name the field / file.

    Tuples become lists in JSON and are turned back into tuples by ``__post_init__``.
    """

    def to_dict(self) -> dict:
        """JSON-able dict."""
        return {k: _jsonable(v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict):
        """Inverse of :meth:`to_dict`; unknown keys raise ``KeyError`` naming them."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise KeyError(f"unknown {cls.__name__} fields {unknown}; known: {sorted(known)}")
        return cls(**data)

    def save(self, path: str | Path) -> Path:
        """Write the config as JSON (atomically: a crash leaves the old file or the new)."""
        return atomic_write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path):
        """Read a config written by :meth:`save` (errors name the file)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no {cls.__name__} at {path}")
        data = read_json(path, what=f"{cls.__name__} file")
        if not isinstance(data, dict):
            raise ValueError(f"{cls.__name__} file {path} must hold a JSON object")
        return cls.from_dict(data)


class SectionedConfig(JsonConfig):
    """Mixin of a config dataclass with sections (see the module docstring).

    Subclasses set ``sections`` (field -> section dataclass), call
    :meth:`coerce_sections` first in ``__post_init__`` and are decorated with
    :func:`sectioned` (outside ``@dataclass``) so the constructor reads flat leaf keywords.
    """

    #: section field -> section dataclass
    sections: ClassVar[dict[str, type]] = {}
    #: version of the nested layout :meth:`to_dict` writes (the flat layout was 1)
    schema_version: ClassVar[int] = 2

    @classmethod
    def schema_versions(cls) -> tuple[int, ...]:
        """The ``"schema"`` values :meth:`from_dict` reads: the flat layout (1) and this one."""
        return (1, cls.schema_version)

    @classmethod
    def _section(cls, name: str, value) -> Any:
        section = cls.sections[name]
        if isinstance(value, section):
            value = dataclasses.asdict(value)
        if not isinstance(value, Mapping):
            raise TypeError(
                f"{cls.__name__}.{name} must be a {section.__name__} or a mapping of its "
                f"fields, got {value!r}"
            )
        known = {f.name for f in dataclasses.fields(section)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise KeyError(f"{cls.__name__}.{name}: unknown {section.__name__} fields {unknown}")
        try:
            return section(**value)
        except (TypeError, ValueError) as err:  # name the field as the config holds it
            text = str(err).replace(f"{section.__name__}.", f"{cls.__name__}.{name}.")
            raise type(err)(text) from err

    def coerce_sections(self) -> None:
        """Turns every section given as a mapping into its dataclass (checked)."""
        for name in self.sections:
            setattr(self, name, self._section(name, getattr(self, name)))

    @classmethod
    def leaf_owners(cls) -> dict[str, str]:
        """Each section leaf -> the section that holds it."""
        return {f.name: name for name, s in cls.sections.items() for f in dataclasses.fields(s)}

    @classmethod
    def flat_keys(cls) -> tuple[str, ...]:
        """The keys besides the fields that :meth:`from_dict` reads: the sections' leaves, schema."""
        return (*cls.leaf_owners(), SCHEMA_KEY)

    @classmethod
    def field_path(cls, leaf: str) -> str:
        """Where a flat field sits: ``"optim.lr"`` for a section leaf, else ``leaf``."""
        owner = cls.leaf_owners().get(leaf)
        return f"{owner}.{leaf}" if owner else leaf

    def __getattr__(self, name: str):
        owner = type(self).leaf_owners().get(name)
        if owner is not None and not name.startswith("__"):
            raise AttributeError(
                f"{type(self).__name__} has no field {name!r}; it is {owner}.{name}"
            )
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def to_dict(self) -> dict:
        """JSON-able nested dict: ``"schema"``, the top-level fields, each section's fields."""
        out: dict[str, Any] = {SCHEMA_KEY: self.schema_version}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in self.sections:
                out[f.name] = {k: _jsonable(v) for k, v in dataclasses.asdict(value).items()}
            else:
                out[f.name] = _jsonable(value)
        return out

    def flat_dict(self) -> dict:
        """JSON-able flat dict of every leaf (the layout before sections)."""
        out: dict[str, Any] = {}
        for key, value in self.to_dict().items():
            if key in self.sections:
                out.update(value)
            elif key != SCHEMA_KEY:
                out[key] = value
        return out

    @classmethod
    def flatten(cls, data: Mapping[str, Any]) -> dict:
        """The leaves a stored dict of either layout holds (no defaults filled in, unchecked).

        For comparing a stored file key by key with :meth:`flat_dict` of a config.
        """
        out: dict[str, Any] = {}
        for key, value in data.items():
            if key in cls.sections and isinstance(value, Mapping):
                out.update(value)
            elif key != SCHEMA_KEY:
                out[key] = value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):
        """Inverse of :meth:`to_dict`; also reads the flat layout (or a mix of both).

        Missing fields take their defaults; unknown keys raise ``KeyError`` naming them.
        A nested section's fields win over the same flat ones.
        """
        if not isinstance(data, Mapping):
            raise TypeError(f"{cls.__name__} data must be a mapping, got {type(data).__name__}")
        data = dict(data)
        version = data.pop(SCHEMA_KEY, 1)
        if isinstance(version, bool) or version not in cls.schema_versions():
            raise ValueError(
                f"{cls.__name__} schema {version!r} is not one this version reads "
                f"{cls.schema_versions()}"
            )
        top = {f.name for f in dataclasses.fields(cls)}
        owners = cls.leaf_owners()
        out: dict[str, Any] = {}
        flat: dict[str, dict] = {name: {} for name in cls.sections}
        unknown = []
        for key, value in data.items():
            if key in cls.sections:
                if isinstance(value, cls.sections[key]):
                    value = dataclasses.asdict(value)
                if not isinstance(value, Mapping):
                    raise TypeError(f"{cls.__name__}.{key} must be a mapping, got {value!r}")
                out[key] = dict(value)
            elif key in top:
                out[key] = value
            elif key in owners:
                flat[owners[key]][key] = value
            else:
                unknown.append(key)
        if unknown:
            raise KeyError(
                f"unknown {cls.__name__} fields {sorted(unknown)}; known: "
                f"{sorted((top - set(cls.sections)) | set(owners))}"
            )
        for name, values in flat.items():
            if values:
                out[name] = {**values, **out.get(name, {})}
        return cls(**out)


def sectioned(cls):
    """Class decorator (outside ``@dataclass``): flat leaf keywords go to their sections.

    ``Cfg(lr=...)`` is ``Cfg(optim={"lr": ...})``; a leaf keyword given beside its
    section (an object or a mapping) goes over that section's value, so
    ``dataclasses.replace(cfg, lr=...)`` keeps the rest of ``cfg.optim``.
    """
    init = cls.__init__
    top = {f.name for f in dataclasses.fields(cls)}

    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        owners = cls.leaf_owners()
        moved: dict[str, dict] = {}
        for key in [k for k in kwargs if k not in top and k in owners]:
            moved.setdefault(owners[key], {})[key] = kwargs.pop(key)
        for name, values in moved.items():
            current = kwargs.get(name, {})
            if isinstance(current, cls.sections[name]):
                current = dataclasses.asdict(current)
            if isinstance(current, Mapping):
                kwargs[name] = {**current, **values}
        init(self, *args, **kwargs)

    cls.__init__ = __init__
    return cls
