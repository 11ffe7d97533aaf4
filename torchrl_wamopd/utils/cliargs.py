"""Command-line helpers: which flags the user passed, and configs layered from file and flags.

A command's config is resolved in this order, later layers winning:
the dataclass defaults, the flags' own defaults, the ``--config`` JSON file, and
the flags the user actually passed.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import inspect
import re
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_wamopd.utils.io import read_json

__all__ = [
    "Flag",
    "add_config_flags",
    "explicit_dests",
    "field_docs",
    "layered_config",
    "read_config_file",
]


def _actions(parser: argparse.ArgumentParser) -> Iterator[argparse.Action]:
    for action in parser._actions:
        yield action
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _actions(sub)


def explicit_dests(parser: argparse.ArgumentParser, argv: Sequence[str]) -> set[str]:
    """The ``dest`` of every option that ``argv`` sets explicitly.

    ``parser`` is deep-copied with every default suppressed and re-parsed, so an option
    left at its default is absent.

    Examples:
        >>> p = argparse.ArgumentParser()
        >>> _ = p.add_argument("--task", default="PushCube-v1")
        >>> _ = p.add_argument("--seed", type=int, default=0)
        >>> sorted(explicit_dests(p, ["--seed", "0"]))
        ['seed']
    """
    quiet = copy.deepcopy(parser)
    for action in _actions(quiet):
        action.default = argparse.SUPPRESS
    for action in _actions(quiet):
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                sub._defaults = {}
    return set(vars(quiet.parse_args(list(argv))))


def read_config_file(path: str | Path, cls: type) -> dict[str, Any]:
    """The fields of a ``--config`` JSON file for dataclass ``cls`` (errors name the file).

    Raises:
        FileNotFoundError: no such file.
        ValueError: torn / invalid JSON, or not a JSON object.
        KeyError: a field ``cls`` does not have.
    """
    path = Path(path)
    data = read_json(path, what="--config")
    if not isinstance(data, dict):
        raise ValueError(f"--config {path} must hold a JSON object, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)} | set(_flat_keys(cls))
    unknown = sorted(set(data) - known)
    if unknown:
        raise KeyError(f"--config {path}: unknown {cls.__name__} fields {unknown}")
    return data


def _flat_keys(cls: type) -> tuple[str, ...]:
    """The keys a sectioned config's ``from_dict`` reads beside its fields (``flat_keys()``)."""
    keys = getattr(cls, "flat_keys", None)
    return tuple(keys()) if keys is not None else ()


def _nest(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with its dotted keys (``"opd.lr"``) merged into nested mappings, over them.

    Examples:
        >>> _nest({"opd": {"lr": 1.0, "epochs": 2}, "opd.lr": 3.0, "seed": 0})
        {'opd': {'lr': 3.0, 'epochs': 2}, 'seed': 0}
    """
    out = {k: v for k, v in data.items() if "." not in k}
    for key, value in data.items():
        if "." not in key:
            continue
        node = out
        *heads, leaf = key.split(".")
        for head in heads:
            inner = node.get(head)
            inner = dict(inner) if isinstance(inner, Mapping) else {}
            node[head] = inner
            node = inner
        node[leaf] = value
    return out


def _leaf(cls: type, path: str) -> tuple[type, Any, dict, str]:
    """``(owner class, owner default, owner type hints, leaf name)`` of a dotted field path.

    The owner default is the section of a default ``cls()`` (its fields' defaults are the
    section's, which a config may set apart from the section class's own).
    """
    *heads, leaf = path.split(".")
    owner, default = cls, None
    for depth, head in enumerate(heads):
        names = {f.name for f in dataclasses.fields(owner)}
        if head not in names:
            raise KeyError(f"{owner.__name__} has no field {head!r} (flag field {path!r})")
        if depth == 0:
            default = cls()
        default = getattr(default, head)
        owner = type(default)
        if not dataclasses.is_dataclass(owner):
            raise TypeError(f"{path!r}: {head!r} is not a config section")
    return owner, default, typing.get_type_hints(owner), leaf


def layered_config(
    cls: type,
    args: argparse.Namespace,
    names: Mapping[str, str],
    base: Mapping[str, Any] | None = None,
    above: Mapping[str, Any] | None = None,
):
    """Build dataclass ``cls`` from flag defaults < ``base`` < ``--config`` < ``above`` < flags passed.

    Args:
        cls: the config dataclass.
        args: parsed arguments; ``args._explicit`` (set by ``wamopd``'s ``main``) names
            the flags given on the command line; without it every non-``None`` flag
            counts as given.
        names: flag ``dest`` -> ``cls`` field.
        base: fields of a named preset (e.g. an OPD recipe), above the flag defaults.
        above: fields over the ``--config`` file, under the flags passed (e.g. another
            file's). A field may be a dotted path into a section (``"opd.lr"``), as a
            flag's may: the config is then built by ``cls.from_dict`` from the nested
            data, as it is for a class with ``flat_keys()`` (a config with sections).

    Examples:
        >>> @dataclasses.dataclass
        ... class Cfg:
        ...     task: str = "PickCube-v1"
        ...     seed: int = 0
        >>> ns = argparse.Namespace(task="PushCube-v1", seed=None, config=None)
        >>> layered_config(Cfg, ns, {"task": "task", "seed": "seed"})
        Cfg(task='PushCube-v1', seed=0)
    """
    explicit = getattr(args, "_explicit", None)
    path = getattr(args, "config", None)
    given, defaults = {}, {}
    for flag, field in names.items():
        value = getattr(args, flag, None)
        if value is None:
            continue
        if explicit is None or flag in explicit:
            given[field] = value
        else:
            defaults[field] = value
    data = {**defaults, **(base or {})}
    if path:
        data.update(read_config_file(path, cls))
    data.update(above or {})
    data.update(given)
    hints = typing.get_type_hints(cls)
    for name, value in data.items():
        if isinstance(value, list) and name in hints and _is_tuple(hints[name]):
            data[name] = tuple(value)  # tuple fields stay tuples (JSON and flags give lists)
    try:
        if _flat_keys(cls) or any("." in k for k in data):  # a config with sections
            return cls.from_dict(_nest(data))
        return cls(**data)
    except (TypeError, ValueError) as err:
        where = f" (from --config {path} and the flags)" if path else ""
        raise type(err)(f"{err}{where}") from err


# ---------------------------------------------------------------------- flags from dataclasses


@dataclasses.dataclass(frozen=True)
class Flag:
    """One command-line option that sets one field of a config dataclass.

    Attributes:
        field: the dataclass field, or a dotted path into a section of it
            (``"opd.lr"``: field ``lr`` of the ``opd`` section).
        option: the option string; ``None``: ``--`` + the field with dashes (dots too).
        choices: allowed values (the type still comes from the field).
        negate: for a ``bool`` field whose default is ``True``: a plain switch that
            sets it to ``False`` (e.g. ``--no-opd-screen``).
        help: the help text; ``None``: the field's entry in the class docstring.
        default: the command's own default where it differs from the dataclass's
            (it still ranks below ``--config``; see :func:`layered_config`).
    """

    field: str
    option: str | None = None
    choices: tuple | None = None
    negate: bool = False
    help: str | None = None
    default: Any = None

    @property
    def option_string(self) -> str:
        """The option as typed: ``option``, or ``--`` + the field with dashes."""
        return self.option or "--" + self.field.replace(".", "-").replace("_", "-")

    @property
    def dest(self) -> str:
        """The ``argparse`` destination of the option."""
        return self.option_string.lstrip("-").replace("-", "_")


def field_docs(cls: type) -> dict[str, str]:
    """Each field's description from the ``Attributes:`` section of ``cls``'s docstring.

    An entry may name several fields (``num_seeds, first_seed: ...``); each gets it.

    Examples:
        >>> @dataclasses.dataclass
        ... class Cfg:
        ...     '''A config.
        ...
        ...     Attributes:
        ...         lr, wd: optimiser settings,
        ...             both floats.
        ...         seed: the seed.
        ...     '''
        ...     lr: float = 1e-3
        ...     wd: float = 0.0
        ...     seed: int = 0
        >>> field_docs(Cfg)["wd"], field_docs(Cfg)["seed"]
        ('optimiser settings, both floats.', 'the seed.')
    """
    doc = inspect.cleandoc(cls.__doc__ or "")
    out: dict[str, str] = {}
    section, names, text = False, [], []

    def flush():
        for n in names:
            out[n] = " ".join(text).replace("``", "").strip()

    for line in doc.splitlines():
        if re.match(r"^\S.*:$", line):  # a section header ("Attributes:", "Examples:")
            flush()
            names, text = [], []
            section = line.strip() == "Attributes:"
            continue
        if not section:
            continue
        m = re.match(r"^ {4}([A-Za-z_][\w, ]*):\s*(.*)$", line)
        if m:
            flush()
            names = [n.strip() for n in m.group(1).split(",")]
            text = [m.group(2)]
        elif line.strip() and names:
            text.append(line.strip())
    flush()
    return out


def _is_tuple(hint) -> bool:
    """Whether a field annotation is ``tuple[...]`` (or ``tuple[...] | None``)."""
    return any(typing.get_origin(h) is tuple for h in (hint, *typing.get_args(hint)))


def _literal_choices(hint) -> tuple | None:
    """The values of a ``Literal[...]`` annotation (or ``Literal[...] | None``)."""
    for h in (hint, *typing.get_args(hint)):
        if typing.get_origin(h) is typing.Literal:
            return typing.get_args(h)
    return None


def _field_type(hint) -> tuple[type, bool]:
    """``(element type, is_sequence)`` of a field annotation (``X | None`` read as ``X``)."""
    literal = _literal_choices(hint)
    if literal is not None:
        return type(literal[0]), False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        rest = [a for a in typing.get_args(hint) if a is not type(None)]
        hint = rest[0] if len(rest) == 1 else str
    if typing.get_origin(hint) in (tuple, list):
        args = typing.get_args(hint)
        return (args[0] if args else str), True
    return (hint if hint in (bool, int, float, str) else str), False


def add_config_flags(
    parser: argparse.ArgumentParser, cls: type, flags: Sequence[Flag | str]
) -> dict[str, str]:
    """Adds one option per ``Flag`` of dataclass ``cls``; returns ``dest -> field``.

    Each option's type, arity, choices and help come from the field: ``int`` /
    ``float`` / ``str`` take one value, a ``Literal[...]`` one of its values, a
    ``tuple[...]`` field one or more, a ``bool`` field gets ``--x`` / ``--no-x``.
    Every option defaults to ``None`` ("not given"), so :func:`layered_config` can
    put the ``--config`` file under the flags the user passed; the help shows the
    dataclass default.

    Examples:
        >>> @dataclasses.dataclass
        ... class Cfg:
        ...     '''Attributes:
        ...         banks: noise banks.
        ...         screen: screen checkpoints.
        ...     '''
        ...     banks: tuple[int, ...] = (0, 1)
        ...     screen: bool = True
        >>> p = argparse.ArgumentParser()
        >>> names = add_config_flags(p, Cfg, ["banks", Flag("screen", "--no-screen", negate=True)])
        >>> ns = p.parse_args(["--banks", "3", "4", "--no-screen"])
        >>> ns.config = None
        >>> layered_config(Cfg, ns, names)
        Cfg(banks=(3, 4), screen=False)
    """
    names: dict[str, str] = {}
    for spec in flags:
        spec = Flag(spec) if isinstance(spec, str) else spec
        owner, section, hints, leaf = _leaf(cls, spec.field)
        defaults = {f.name: f for f in dataclasses.fields(owner)}
        if leaf not in defaults:
            raise KeyError(f"{owner.__name__} has no field {leaf!r} (flag {spec.option_string})")
        f = defaults[leaf]
        default = f.default if f.default is not dataclasses.MISSING else None
        if section is not None:
            default = getattr(section, leaf)
        if spec.default is not None:
            default = spec.default
        option, dest = spec.option_string, spec.dest
        elem, seq = _field_type(hints[leaf])
        text = spec.help if spec.help is not None else field_docs(owner).get(leaf, "")
        if spec.negate:
            if elem is not bool or default is not True:
                raise ValueError(f"{owner.__name__}.{leaf}: negate needs a bool default True")
            parser.add_argument(option, dest=dest, action="store_const", const=False,
                                default=None, help=text)  # fmt: skip
        else:
            kw: dict[str, Any] = {"dest": dest, "default": spec.default}
            if elem is bool:
                kw["action"] = argparse.BooleanOptionalAction
            else:
                kw["type"] = elem
                if seq:
                    kw["nargs"] = "*" if default == () else "+"
            choices = spec.choices or _literal_choices(hints[leaf])
            if choices is not None:
                kw["choices"] = list(choices)
            shown = list(default) if isinstance(default, tuple) else default
            if "(default:" not in text:
                text = f"{text} (default: {shown})".strip()
            parser.add_argument(option, help=text, **kw)
        names[dest] = spec.field
    return names
