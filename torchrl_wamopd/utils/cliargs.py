"""Command-line helpers: which flags the user passed, and configs layered from file and flags.

A command's config is resolved in this order, later layers winning:
the dataclass defaults, the flags' own defaults, the ``--config`` JSON file, and
the flags the user actually passed.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_wamopd.utils.io import read_json

__all__ = ["explicit_dests", "layered_config", "read_config_file"]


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
    try:
        return cls(**data)
    except (TypeError, ValueError) as err:
        where = f" (from --config {path} and the flags)" if path else ""
        raise type(err)(f"{err}{where}") from err
