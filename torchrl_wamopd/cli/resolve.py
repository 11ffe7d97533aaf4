"""A ``wamopd`` command's config, resolved and validated before anything is written.

The resolution order is the flags' defaults, then ``--config FILE.json`` (where a
command has a config class), then the flags given on the command line
(:mod:`torchrl_wamopd.cli.flags`); :func:`guard_out` then refuses an output folder
that another config wrote. Only the parsed command's modules are imported.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_wamopd.cli import commands, flags
from torchrl_wamopd.cli.parser import GUARDED
from torchrl_wamopd.utils.checks import check_float, check_int, check_seed, check_seeds
from torchrl_wamopd.utils.io import read_json

__all__ = ["guard_out", "resolve_config"]

# ---------------------------------------------------------------------- helpers


def _as_json(obj):
    """``obj`` as JSON would give it back (tuples become lists)."""
    return json.loads(json.dumps(obj, default=str))


def _flags_config(args: argparse.Namespace) -> dict:
    """The config of a command without a config class: its flags, less run control."""
    return {
        k: v
        for k, v in vars(args).items()
        if k not in commands._NOT_CONFIG and not k.startswith("_")
    }


def _stored_config(out: Path, args: argparse.Namespace) -> tuple[Path, dict] | None:
    """The resolved config an earlier run left in ``out`` (``None``: none, or unknown)."""
    if args.command in ("opd", "ppo", "ppo-student") and (out / "config.json").is_file():
        path = out / "config.json"
        return path, read_json(path, what="run config")
    path = out / "command.json"
    if not path.is_file():
        return None
    data = read_json(path, what="command record")
    if not isinstance(data, dict):
        return None
    if data.get("command") not in (None, args.command):
        return path, {"command": data.get("command")}
    for key in ("resolved_config", "release_config", "opd_config"):
        if key in data:
            return path, data[key]
    return None  # an older record without its config: cannot tell


def guard_out(args: argparse.Namespace, resolved: dict) -> None:
    """Refuse an output folder written with another config (unless ``--overwrite``)."""
    if args.command not in GUARDED or getattr(args, "out", None) is None:
        return
    if getattr(args, "resume", False):
        if getattr(args, "overwrite", False):
            raise ValueError(
                "--resume continues the run in --out, --overwrite replaces it: pick one"
            )
        return  # the trainers refuse to resume with another config themselves
    stored = _stored_config(Path(args.out), args)
    if stored is None or getattr(args, "overwrite", False):
        return
    path, old = stored
    new = _as_json(resolved)
    if old == new:
        return
    if isinstance(old, dict) and set(old) <= {"command"}:
        detail = f"it holds a {old.get('command')!r} run"
    elif isinstance(old, dict):
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        detail = "; ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in diff[:8])
    else:
        detail = f"unreadable record {old!r}"
    raise ValueError(
        f"--out {args.out} was written by another config ({path.name}: {detail}); "
        "pass --overwrite to replace it, or choose another --out"
    )


# ---------------------------------------------------------------------- resolved configs
def _resolve_smoke(args) -> dict:
    check_int(args.steps, "--steps", low=1)
    check_seed(args.seed, "--seed")
    check_int(args.image_size, "--image-size", low=8)
    return _flags_config(args)


def _check_inputs(args) -> None:
    """Input folders named by flags exist (checked before anything is written)."""
    # (--demos may name a folder to generate demonstrations into)
    checks = (("release", "card.json"), ("codec", None), ("teacher", None))
    for flag, marker in checks:
        value = getattr(args, flag, None)
        if value is None:
            continue
        path = Path(value)
        if not path.is_dir():
            raise FileNotFoundError(f"--{flag} {path}: no such folder")
        if marker is not None and not (path / marker).is_file():
            raise FileNotFoundError(f"--{flag} {path}: no {marker} (not a release folder)")


def _resolve_release(args) -> dict:
    _check_inputs(args)
    return flags.release_config_from_args(args).to_dict()


def _resolve_opd(args) -> dict:
    _check_inputs(args)
    return flags.opd_config_from_args(args).to_dict()


def _resolve_eval(args) -> dict:
    _check_inputs(args)
    check_int(args.seeds, "--seeds", low=1)
    check_int(args.first_seed, "--first-seed", low=0)
    split = commands.eval_split(args.split)
    base = split.start + args.first_seed
    check_seeds(range(base, base + args.seeds), f"{args.split} eval seeds", split=split)
    commands._check_banks(args.banks)
    commands._check_max_macro_steps(args.max_macro_steps)
    check_int(args.video, "--video", low=0)
    for spec in args.adapters or []:
        name, _, path = spec.partition("=")
        if not name or not path:
            raise ValueError(f"--adapters expects NAME=PATH, got {spec!r}")
        if name in ("teacher", "released"):
            raise ValueError(f"--adapters name {name!r} is taken by a reference model")
        if not Path(path).is_file():
            raise FileNotFoundError(f"--adapters {name}={path}: no such file")
    scales = [check_float(x, "--noise-scales", low=0.0) for x in args.noise_scales or []]
    if len(set(scales)) != len(scales):
        raise ValueError(f"--noise-scales has repeats: {args.noise_scales}")
    return _flags_config(args)


def _resolve_quickstart(args) -> dict:
    _check_inputs(args)
    check_int(args.seeds, "--seeds", low=1)
    commands._check_banks(args.banks)
    commands._check_max_macro_steps(args.max_macro_steps)
    for flag in ("contexts", "trajectories", "epochs"):
        if getattr(args, flag) is not None:
            check_int(getattr(args, flag), f"--{flag}", low=1)
    return _flags_config(args)


def _resolve_ppo(args) -> dict:
    return flags.ppo_config_from_args(args).to_dict()


def _resolve_ppo_student(args) -> dict:
    _check_inputs(args)
    return flags.student_ppo_config_from_args(args).to_dict()


def _resolve_compare(args) -> dict:
    return flags.compare_config_from_args(args).to_dict()


_RESOLVERS = {
    "smoke": _resolve_smoke,
    "demos": _resolve_release,
    "train-codec": _resolve_release,
    "train-teacher": _resolve_release,
    "distill-student": _resolve_release,
    "release": _resolve_release,
    "opd": _resolve_opd,
    "eval": _resolve_eval,
    "quickstart": _resolve_quickstart,
    "compare": _resolve_compare,
    "ppo": _resolve_ppo,
    "ppo-student": _resolve_ppo_student,
}


def resolve_config(args: argparse.Namespace) -> dict:
    """The validated config of the parsed command ``args``, as JSON-able data.

    Examples:
        >>> from torchrl_wamopd.cli.parser import build_parser
        >>> args = build_parser(["opd"]).parse_args(["opd", "--out", "/tmp/o", "--epochs", "2"])
        >>> cfg = resolve_config(args)
        >>> cfg["task"], cfg["mode"], cfg["epochs"]  # the default recipe is iterative
        ('PushCube-v1', 'iterative', 2)
    """
    return _as_json(_RESOLVERS[args.command](args))
