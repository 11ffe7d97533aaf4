"""Command-line helpers: which flags the user passed, and configs layered from file and flags.

Every command's config is resolved by :func:`resolve_layers`, later layers winning:
the dataclass defaults, the flags' own defaults, the release card (fields no other
layer sets), a named recipe, the ``--config`` JSON file, section files (``--opd-config``),
fields derived from other options, and the flags the user actually passed.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import inspect
import re
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_wamopd.utils.io import read_json

__all__ = [
    "Flag",
    "add_config_flags",
    "explicit_dests",
    "field_docs",
    "canonical",
    "read_config_file",
    "resolve_layers",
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
        ValueError: a ``"schema"`` that ``cls`` does not read (``cls.schema_versions()``).
    """
    path = Path(path)
    data = read_json(path, what="--config")
    if not isinstance(data, dict):
        raise ValueError(f"--config {path} must hold a JSON object, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)} | set(_flat_keys(cls))
    unknown = sorted(set(data) - known)
    if unknown:
        raise KeyError(f"--config {path}: unknown {cls.__name__} fields {unknown}")
    versions = getattr(cls, "schema_versions", None)
    if versions is not None and "schema" in data:  # (the layers drop it: check it here)
        version = data["schema"]
        if isinstance(version, bool) or version not in versions():
            raise ValueError(
                f"--config {path}: {cls.__name__} schema {version!r} is not one this version "
                f"reads {tuple(versions())}"
            )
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


def _section_type(hint) -> type | None:
    """The dataclass of a field annotated ``Section`` or ``Section | None`` (else ``None``)."""
    for arg in (hint, *typing.get_args(hint)):
        if isinstance(arg, type) and dataclasses.is_dataclass(arg):
            return arg
    return None


def _merge(data: dict, layer: Mapping) -> dict:
    """``data`` updated by ``layer``, nested mappings key by key (at every depth)."""
    for key, value in layer.items():
        if isinstance(value, Mapping) and isinstance(data.get(key), Mapping):
            data[key] = _merge(dict(data[key]), value)
        else:
            data[key] = value
    return data


def canonical(cls: type, data: Mapping[str, Any]) -> dict[str, Any]:
    """One layer of a config as nested mappings keyed like ``cls``'s fields.

    Dotted keys (``"opd.lr"``) become nested mappings; a sectioned config's flat leaf
    (``lr`` of ``OPDConfig``) goes into its section (``optim``); a field whose type is a
    config dataclass (``CompareConfig.opd``) is made canonical for that class; a list
    given for a ``tuple`` field becomes a tuple. Layers in this form merge key by key,
    so a higher layer's value wins whatever layout either layer was written in.

    Examples:
        >>> from torchrl_wamopd.trainers import OPDConfig
        >>> canonical(OPDConfig, {"lr": 1e-3, "optim.batch_size": 4, "rounds": 2})
        {'optim': {'lr': 0.001, 'batch_size': 4}, 'rounds': 2}
    """
    if dataclasses.is_dataclass(data) and not isinstance(data, type):
        data = data.to_dict() if hasattr(data, "to_dict") else dataclasses.asdict(data)
    data = {k: v for k, v in _nest(dict(data)).items() if k != "schema"}
    if not dataclasses.is_dataclass(cls):
        return data
    owners = getattr(cls, "leaf_owners", dict)()
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in owners:
            key, value = owners[key], {key: value}
        sub = _section_type(hints.get(key))
        if sub is not None and (isinstance(value, Mapping) or dataclasses.is_dataclass(value)):
            value = canonical(sub, value)
        elif isinstance(value, list) and key in hints and _is_tuple(hints[key]):
            value = tuple(value)  # tuple fields stay tuples (JSON and flags give lists)
        _merge(out, {key: value})
    return out


def _naming(err: Exception, cls: type, origins: Mapping[str, str]) -> Exception:
    """``err`` with the flag or file that set the field it names (``Cls.field (--flag)``)."""
    msg = err.args[0] if isinstance(err, KeyError) and err.args else str(err)
    m = re.match(rf"{cls.__name__}\.([\w.]+)(\[\d+\])?", msg)
    field = m.group(1) if m else None
    while field and field not in origins and "." in field:
        field = field.rpartition(".")[0]
    if field in origins:
        msg = f"{m.group(0)} ({origins[field]}){msg[m.end() :]}"
    elif origins.get("--config"):
        msg = f"{msg} (from {origins['--config']} and the flags)"
    return type(err)(msg)


def _paths(data: Mapping, prefix: str = "", *, leaves: bool = False) -> Iterator[str]:
    """The dotted path of every leaf (and, unless ``leaves``, every section) of ``data``."""
    for key, value in data.items():
        path = f"{prefix}{key}"
        if not (leaves and isinstance(value, Mapping)):
            yield path
        if isinstance(value, Mapping):
            yield from _paths(value, path + ".", leaves=leaves)


def resolve_layers(cls: type, args: argparse.Namespace, names: Mapping[str, str], *,
                   recipe: Mapping | None = None, card: Callable[[dict], dict] | None = None,
                   files: Mapping[str, tuple[str, type]] | None = None,
                   over: Mapping | None = None):  # fmt: skip
    """The config ``cls`` of a command: release card < recipe < ``--config`` < flags typed.

    The one resolver of every ``wamopd`` command. Each layer is made :func:`canonical`
    and replaces the fields it sets (sections key by key); the flags' own defaults go
    under everything, the release card fills only what no other layer sets.

    Args:
        cls: the config dataclass.
        args: the parsed options; ``args.config`` is the ``--config`` file and
            ``args._explicit`` (set by ``wamopd``'s ``main``) names the flags typed;
            without it every flag that is not ``None`` counts as typed.
        names: flag ``dest`` -> field, ``"section.key"`` for a key of a section.

    Keyword Args:
        recipe: the named recipe's fields.
        card: the fields read from the release card, given the fields of the layers
            above it (task, release); it fills only the fields no other layer sets.
        files: ``dest`` -> ``(section, section class)`` of files that set a section,
            over the ``--config`` file's (e.g. ``--opd-config``).
        over: fields the command derives from other options (e.g. ``--seed``), over
            the files and under the flags typed.

    Raises:
        TypeError, ValueError, KeyError: a bad value, or a file's unknown field; the
            message names the field and the flag or file that set it.

    Examples:
        >>> from torchrl_wamopd.workflow_config import EvalConfig
        >>> ns = argparse.Namespace(config=None, seeds=3, split=None)
        >>> resolve_layers(EvalConfig, ns, {"seeds": "num_seeds", "split": "split"}).num_seeds
        3
        >>> resolve_layers(EvalConfig, argparse.Namespace(config=None, seeds=0), {"seeds": "num_seeds"})
        Traceback (most recent call last):
        ...
        ValueError: EvalConfig.num_seeds (--seeds) must be >= 1, got 0
    """
    explicit = getattr(args, "_explicit", None)
    origins: dict[str, str] = {}
    layers: list[dict] = []

    def add(layer: Mapping, where: str) -> None:
        layers.append(canonical(cls, layer))
        origins.update(dict.fromkeys(_paths(layers[-1]), where))

    if recipe:
        add(recipe, "the recipe")
    path = getattr(args, "config", None)
    if path:
        add(read_config_file(path, cls), f"--config {path}")
        origins["--config"] = f"--config {path}"
    for dest, (section, section_cls) in (files or {}).items():
        if getattr(args, dest, None):
            flag = "--" + dest.replace("_", "-")
            try:
                fields = read_config_file(getattr(args, dest), section_cls)
            except (KeyError, ValueError) as err:
                msg = err.args[0] if isinstance(err, KeyError) else str(err)
                raise type(err)(msg.replace("--config", flag, 1)) from err
            add({section: fields}, f"{flag} {getattr(args, dest)}")
    if over:
        add(over, "the options")
    typed, defaults = {}, {}
    for dest, field in names.items():
        value = getattr(args, dest, None)
        if value is None:
            continue
        one = canonical(cls, {field: value})
        if explicit is None or dest in explicit:
            _merge(typed, one)  # a Flag's dest is its option
            origins.update(dict.fromkeys(_paths(one, leaves=True), "--" + dest.replace("_", "-")))
        else:
            _merge(defaults, one)
    layers.append(typed)
    above: dict = {}
    for layer in layers:
        _merge(above, layer)
    data = defaults
    if card is not None:
        derived = canonical(cls, card(_merge(dict(data), above)))
        _merge(data, {k: v for k, v in derived.items() if k not in above})
    _merge(data, above)
    try:
        build = getattr(cls, "from_dict", None)
        return build(data) if build is not None else cls(**data)
    except (TypeError, ValueError, KeyError) as err:
        raise _naming(err, cls, origins) from err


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
            (it still ranks below ``--config``; see :func:`resolve_layers`).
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
    Every option defaults to ``None`` ("not given"), so :func:`resolve_layers` can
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
        >>> resolve_layers(Cfg, ns, names)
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
