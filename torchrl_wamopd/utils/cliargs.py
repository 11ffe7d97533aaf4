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
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise KeyError(f"--config {path}: unknown {cls.__name__} fields {unknown}")
    return data


def layered_config(
    cls: type,
    args: argparse.Namespace,
    names: Mapping[str, str],
    base: Mapping[str, Any] | None = None,
):
    """Build dataclass ``cls`` from flag defaults < ``base`` < ``--config`` file < flags passed.

    Args:
        cls: the config dataclass.
        args: parsed arguments; ``args._explicit`` (set by ``wamopd``'s ``main``) names
            the flags given on the command line; without it every non-``None`` flag
            counts as given.
        names: flag ``dest`` -> ``cls`` field.
        base: fields of a named preset (e.g. an OPD recipe), above the flag defaults.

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
    data.update(given)
    hints = typing.get_type_hints(cls)
    for name, value in data.items():
        if isinstance(value, list) and name in hints and _is_tuple(hints[name]):
            data[name] = tuple(value)  # tuple fields stay tuples (JSON and flags give lists)
    try:
        return cls(**data)
    except (TypeError, ValueError) as err:
        where = f" (from --config {path} and the flags)" if path else ""
        raise type(err)(f"{err}{where}") from err


# ---------------------------------------------------------------------- flags from dataclasses


@dataclasses.dataclass(frozen=True)
class Flag:
    """One command-line option that sets one field of a config dataclass.

    Attributes:
        field: the dataclass field.
        option: the option string; ``None``: ``--`` + the field with dashes.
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
        return self.option or "--" + self.field.replace("_", "-")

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
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    defaults = {f.name: f for f in dataclasses.fields(cls)}
    names: dict[str, str] = {}
    for spec in flags:
        spec = Flag(spec) if isinstance(spec, str) else spec
        if spec.field not in defaults:
            raise KeyError(
                f"{cls.__name__} has no field {spec.field!r} (flag {spec.option_string})"
            )
        f = defaults[spec.field]
        default = f.default if f.default is not dataclasses.MISSING else None
        if spec.default is not None:
            default = spec.default
        option, dest = spec.option_string, spec.dest
        elem, seq = _field_type(hints[spec.field])
        text = spec.help if spec.help is not None else docs.get(spec.field, "")
        if spec.negate:
            if elem is not bool or default is not True:
                raise ValueError(f"{cls.__name__}.{spec.field}: negate needs a bool default True")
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
            choices = spec.choices or _literal_choices(hints[spec.field])
            if choices is not None:
                kw["choices"] = list(choices)
            shown = list(default) if isinstance(default, tuple) else default
            if "(default:" not in text:
                text = f"{text} (default: {shown})".strip()
            parser.add_argument(option, help=text, **kw)
        names[dest] = spec.field
    return names
