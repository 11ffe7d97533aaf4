"""Pickle-free checkpoint helpers (safetensors weights + JSON config) with clear errors."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import torch
from torch import nn


def save_checkpoint(
    module: nn.Module, config: dict, directory: Path, *, weights: str, config_name: str
) -> Path:
    """Write ``module``'s state as safetensors and ``config`` as JSON into ``directory``."""
    from safetensors.torch import save_file

    directory = Path(directory)
    try:  # a config that cannot be written is refused before any file is touched
        text = json.dumps(config, indent=2)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{directory / config_name}: the config is not JSON data ({err})") from err
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous() for k, v in module.state_dict().items()}
    # both files written aside first, then each replaced whole (weights first): a folder
    # never holds new weights under an old config because the config failed to write
    tmp_w, tmp_c = directory / f".{weights}.tmp", directory / f".{config_name}.tmp"
    save_file(state, str(tmp_w))
    tmp_c.write_text(text)
    os.replace(tmp_w, directory / weights)
    os.replace(tmp_c, directory / config_name)
    return directory


def load_config(path: Path, config_cls) -> dict:
    """Read a JSON config for ``config_cls``; errors name the file and the bad fields."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"missing config file {path}")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"corrupt config file {path}: {err}") from err
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} must hold a JSON object")
    known = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"config file {path} has unknown fields {unknown}")
    return data


def load_tensors(path: Path) -> dict[str, torch.Tensor]:
    """Read a safetensors file; errors name the file."""
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"missing weights file {path}")
    try:
        return load_file(str(path))
    except Exception as err:  # safetensors raises its own error types
        raise ValueError(f"corrupt weights file {path}: {err}") from err


def check_and_load(module: nn.Module, state: dict[str, torch.Tensor], path: Path) -> None:
    """Strictly load ``state`` into ``module``; a missing / unexpected / mis-shaped key is named."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing:
        raise KeyError(f"{path}: missing key(s) {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    if unexpected:
        raise KeyError(
            f"{path}: unexpected key(s) {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}"
        )
    for key, value in state.items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise ValueError(f"{path}: key {key!r} holds non-finite values (NaN or inf)")
        if tuple(own[key].shape) != tuple(value.shape):
            raise ValueError(
                f"{path}: key {key!r} has shape {tuple(value.shape)}, the model expects "
                f"{tuple(own[key].shape)} (config / checkpoint mismatch)"
            )
    module.load_state_dict(state, strict=True)


def load_state(module: nn.Module, path: Path) -> None:
    """``check_and_load(module, load_tensors(path), path)``."""
    check_and_load(module, load_tensors(path), Path(path))
