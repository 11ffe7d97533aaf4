"""Pickle-free checkpoint helpers (safetensors weights + JSON config) with clear errors.

Saving is all-or-nothing (:func:`~torchrl_wamopd.utils.io.atomic_files`): the weights
and the config are written aside, then both replace the old pair, so a folder never
holds new weights under an old config. Loading checks everything before the first
tensor is copied (:func:`validate_state`): missing or extra keys, shapes that do not
match the config, tensors of the wrong kind, NaN / inf, a torn or empty file. The
errors name the file and the tensor, and the module in memory is left as it was.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from torchrl_wamopd.utils.io import atomic_files, writing

__all__ = [
    "build_config",
    "check_and_load",
    "load_config",
    "load_state",
    "load_tensors",
    "load_torch_file",
    "save_checkpoint",
    "validate_state",
]


def _few(keys: list[str]) -> str:
    return f"{keys[:5]}{' ...' if len(keys) > 5 else ''}"


def save_checkpoint(
    module: nn.Module, config: dict, directory: Path, *, weights: str, config_name: str
) -> Path:
    """Write ``module``'s state as safetensors and ``config`` as JSON into ``directory``.

    All or nothing: a config that is not JSON data is refused before any file is
    touched, and a failure while writing (a full disk) leaves both old files as they
    were.

    Raises:
        TypeError: ``config`` is not JSON data.
        OSError: a write failed; the message names the file.
    """
    from safetensors.torch import save_file

    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise FileExistsError(f"{directory} is a file, not a checkpoint directory")
    try:  # a config that cannot be written is refused before any file is touched
        text = json.dumps(config, indent=2)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{directory / config_name}: the config is not JSON data ({err})") from err
    state = {k: v.detach().contiguous() for k, v in module.state_dict().items()}
    with atomic_files(directory / weights, directory / config_name) as (tmp_w, tmp_c):
        with writing(directory / weights):
            save_file(state, str(tmp_w))
        with writing(directory / config_name):
            tmp_c.write_text(text)
    return directory


def load_config(path: Path, config_cls=None, *, fields: Any = None) -> dict:
    """Read a JSON config for ``config_cls`` (or with the top-level ``fields``).

    Errors name the file and the bad fields.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"missing config file {path}")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"corrupt config file {path}: {err}") from err
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} must hold a JSON object, got {type(data).__name__}")
    known = set(fields) if fields is not None else {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"config file {path} has unknown fields {unknown}")
    return data


def build_config(data: Any, config_cls, path: Path):
    """``config_cls(**data)``; a missing or invalid field is raised naming ``path``.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> build_config({"width": -1}, WAMConfig, Path("m/config.json"))
        Traceback (most recent call last):
        ...
        ValueError: config file m/config.json: WAMConfig.width must be >= 1, got -1
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"config file {path}: {config_cls.__name__} must be a JSON object")
    known = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"config file {path} has unknown fields {unknown}")
    try:
        return config_cls(**data)
    except (TypeError, ValueError) as err:
        raise type(err)(f"config file {path}: {err}") from err


def load_tensors(path: Path) -> dict[str, torch.Tensor]:
    """Read a safetensors file; a missing, empty or torn file raises naming it."""
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"missing weights file {path}")
    if path.stat().st_size == 0:
        raise ValueError(f"corrupt weights file {path}: the file is empty")
    try:
        return load_file(str(path))
    except Exception as err:  # safetensors raises its own error types
        raise ValueError(f"corrupt weights file {path}: {err}") from err


def load_torch_file(path: Path, *, what: str = "checkpoint") -> Any:
    """``torch.load(path, weights_only=True)`` on CPU; a torn or foreign file is named.

    Raises:
        ValueError: no file, an empty file, or one ``torch.load`` cannot read.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no {what} at {str(path)!r}")
    if path.stat().st_size == 0:
        raise ValueError(f"{what} {str(path)!r} is empty (torn by a crash?)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # pickle, zip and torch errors alike
        raise ValueError(f"{what} {str(path)!r} is torn or not a torch file: {err}") from err


def validate_state(
    own: Mapping[str, torch.Tensor], state: Any, source: str | Path, *, what: str = "key"
) -> None:
    """Check ``state`` against ``own`` (a ``state_dict``) before anything is copied.

    Raises:
        TypeError: ``state`` is not a mapping, or an entry is not a tensor or is of
            another kind (floating vs integer / bool) than the model's.
        KeyError: keys missing from ``state`` or not in the model.
        ValueError: a shape differs from the model's (the config does not match the
            weights) or a floating tensor holds NaN / inf.
    """
    if not isinstance(state, Mapping):
        raise TypeError(f"{source}: expected a state dict, got {type(state).__name__}")
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing:
        raise KeyError(f"{source}: missing {what}(s) {_few(missing)}")
    if unexpected:
        raise KeyError(f"{source}: unexpected {what}(s) {_few(unexpected)}")
    for key, value in state.items():
        mine = own[key]
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"{source}: {what} {key!r} is a {type(value).__name__}, not a tensor")
        if tuple(mine.shape) != tuple(value.shape):
            raise ValueError(
                f"{source}: {what} {key!r} has shape {tuple(value.shape)}, the model expects "
                f"{tuple(mine.shape)} (config / checkpoint mismatch)"
            )
        if value.is_floating_point() != mine.is_floating_point() or (
            (value.dtype == torch.bool) != (mine.dtype == torch.bool)
        ):
            raise TypeError(
                f"{source}: {what} {key!r} has dtype {value.dtype}, the model holds {mine.dtype}"
            )
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise ValueError(f"{source}: {what} {key!r} holds non-finite values (NaN or inf)")


def check_and_load(module: nn.Module, state: dict[str, torch.Tensor], path: Path) -> None:
    """Strictly load ``state`` into ``module``, all checks first (see :func:`validate_state`).

    ``module`` is unchanged unless every key, shape, kind and value is valid.
    """
    validate_state(module.state_dict(), state, path)
    module.load_state_dict(state, strict=True)


def load_state(module: nn.Module, path: Path) -> None:
    """``check_and_load(module, load_tensors(path), path)``."""
    check_and_load(module, load_tensors(path), Path(path))
