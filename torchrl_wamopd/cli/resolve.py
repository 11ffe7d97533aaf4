"""A ``wamopd`` command's config, resolved and validated before anything is written.

The resolution order is the flags' defaults, then ``--config FILE.json`` (where a
command has a config class), then the flags given on the command line
(:mod:`torchrl_wamopd.cli.flags`), all by one resolver,
:func:`~torchrl_wamopd.utils.cliargs.resolve_layers`, which also puts the release card and
a named recipe under the file. :func:`guard_out` then
refuses an output folder that another config wrote. Only the parsed command's
modules are imported.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from torchrl_wamopd.cli import commands, flags
from torchrl_wamopd.cli.parser import GUARDED
from torchrl_wamopd.utils.checks import check_int, check_seed
from torchrl_wamopd.utils.cliargs import resolve_layers
from torchrl_wamopd.utils.io import read_json

__all__ = ["eval_config", "guard_out", "quickstart_config", "resolve_config", "resolve_layers"]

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
    """Refuse an output folder written with another config (unless ``--overwrite``).

    Any command's ``--out`` that names an existing file (not a folder) is refused.
    """
    out = getattr(args, "out", None)
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        raise FileExistsError(f"--out {out} is a file, not a folder; choose another --out")
    if args.command not in GUARDED or out is None:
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


# ---------------------------------------------------------------------- card layers
def _card_horizon(fields: dict) -> dict:
    """The release card's episode length, ``max_macro_steps`` (``{}``: no card to read)."""
    from torchrl_wamopd.releases import release_card, release_horizon

    try:
        card = release_card(fields.get("task", "PushCube-v1"), path=fields.get("release"))
    except FileNotFoundError:  # no release: the command that loads it says so
        return {}
    return {"max_macro_steps": release_horizon(card)}


def eval_config(args: argparse.Namespace):
    """The :class:`~torchrl_wamopd.workflow_config.EvalConfig` of ``wamopd eval``'s options."""
    from torchrl_wamopd.workflow_config import EvalConfig

    cfg = getattr(args, "_config", None)
    if not isinstance(cfg, EvalConfig):
        names = {f.dest: f.field for f in flags.EVAL_FLAGS}
        cfg = args._config = resolve_layers(EvalConfig, args, names, card=_card_horizon)
    return cfg


def quickstart_config(args: argparse.Namespace):
    """The :class:`~torchrl_wamopd.workflow_config.QuickstartConfig` of ``wamopd quickstart``.

    Its ``opd`` section: the ``--config`` file's, then ``--opd-config FILE`` (an
    ``OPDConfig`` JSON file), then ``--contexts`` / ``--trajectories`` / ``--epochs``;
    the named recipe goes under all of them (:meth:`QuickstartConfig.opd_overrides`).
    """
    from torchrl_wamopd.trainers.config import OPDConfig
    from torchrl_wamopd.workflow_config import QuickstartConfig

    cfg = getattr(args, "_config", None)
    if isinstance(cfg, QuickstartConfig):
        return cfg
    path = getattr(args, "config", None)
    if path:  # the --config of an OPDConfig file before QuickstartConfig had one
        data = read_json(Path(path), what="--config")
        opd_fields = {f.name for f in dataclasses.fields(OPDConfig)}
        known = {f.name for f in dataclasses.fields(QuickstartConfig)}
        if isinstance(data, dict) and set(data) - known and set(data) <= opd_fields:
            raise KeyError(f"--config {path} holds OPDConfig fields, not a QuickstartConfig: "
                           "pass an OPD recipe file as --opd-config")  # fmt: skip
    names = {f.dest: f.field for f in flags.QUICKSTART_FLAGS}
    names |= {f.dest: f"opd.{f.field}" for f in flags.QUICKSTART_OPD_FLAGS}
    cfg = resolve_layers(QuickstartConfig, args, names, card=_card_horizon,
                         files={"opd_config": ("opd", OPDConfig)})  # fmt: skip
    args._config = cfg
    return cfg


# ---------------------------------------------------------------------- resolved configs
def _resolve_smoke(args) -> dict:
    check_int(args.steps, "--steps", low=1)
    check_seed(args.seed, "--seed")
    check_int(args.image_size, "--image-size", low=8)
    return _flags_config(args)


def _check_inputs(args) -> None:
    """Input folders named by flags exist (checked before anything is written).

    ``--release`` also takes the name of a packaged release that is no folder here
    (``PushCube-v1+PullCube-v1``); it is replaced by that release's folder.
    """
    from torchrl_wamopd.releases import released_dir

    # (--demos may name a folder to generate demonstrations into, or a trajectory file)
    checks = (("release", "card.json"), ("codec", None), ("teacher", None))
    for flag, marker in checks:
        value = getattr(args, flag, None)
        if value is None:
            continue
        path = Path(value)
        if flag == "release" and not path.is_dir():
            packaged = released_dir(str(value))
            if (packaged / "card.json").is_file():
                args.release = str(packaged)
                continue
        if not path.is_dir():
            raise FileNotFoundError(f"--{flag} {path}: no such folder")
        if marker is not None and not (path / marker).is_file():
            raise FileNotFoundError(f"--{flag} {path}: no {marker} (not a release folder)")
    _task_of_release(args)


def _task_of_release(args) -> None:
    """``--release DIR`` without ``--task``: the task is the release's own (a pair's first).

    A ``--task`` the release was not made for is refused, naming both; a task set by
    ``--config`` still wins over the release's (it is the layer above).
    """
    from torchrl_wamopd.releases import release_card

    release = getattr(args, "release", None)
    if release is None or not hasattr(args, "task"):
        return
    card = release_card(None, path=release)
    tasks = list(card.get("tasks") or [card.get("task")])
    explicit = getattr(args, "_explicit", None)
    typed = args.task is not None and (explicit is None or "task" in explicit)
    if not typed:
        args.task = tasks[0]  # (not a typed flag, so a --config file's task is above it)
    elif args.task not in tasks:
        raise ValueError(f"--task {args.task}: the release {release} was made for {tasks}")


def _check_demo_file(cfg) -> None:
    """A ManiSkill trajectory file the release replays (``--demos FILE.h5``) is usable.

    Read without a simulator: both files, the task, every episode's control mode and
    seed (inside the demo split); a bad file raises ``TrajectoryFileError`` naming it.
    """
    if getattr(cfg.demos, "demo_file", None) is None:
        return
    from torchrl_wamopd.envs.trajectory_files import CONTROL_MODE, read_trajectory_file
    from torchrl_wamopd.utils.checks import DEMO_SEEDS

    read_trajectory_file(cfg.demos.demo_file, task=cfg.task, control_mode=CONTROL_MODE,
                         seed_range=DEMO_SEEDS, min_episodes=cfg.demos.num_demos)  # fmt: skip


def _resolve_release(args) -> dict:
    _check_inputs(args)
    cfg = flags.release_config_from_args(args)
    if cfg.tasks and args.command != "release":
        raise ValueError(
            f"wamopd {args.command} runs one task's stage; this config holds tasks={list(cfg.tasks)} "
            "(a multi-task pair): run `wamopd release` with it, which runs every stage per task"
        )
    _check_demo_file(cfg)
    return cfg.to_dict()


def _resolve_opd(args) -> dict:
    _check_inputs(args)
    return flags.opd_config_from_args(args).to_dict()


def _resolve_eval(args) -> dict:
    _check_inputs(args)
    cfg = eval_config(args)
    for name, path in cfg.adapter_paths().items():
        if not Path(path).is_file():
            raise FileNotFoundError(f"--adapters {name}={path}: no such file")
    check_int(args.video, "--video", low=0)
    return cfg.to_dict()


def _resolve_quickstart(args) -> dict:
    _check_inputs(args)
    return quickstart_config(args).to_dict()


def _resolve_ppo(args) -> dict:
    return flags.ppo_config_from_args(args).to_dict()


def _resolve_ppo_student(args) -> dict:
    _check_inputs(args)
    return flags.student_ppo_config_from_args(args).to_dict()


def _resolve_ppo_demos(args) -> dict:
    check_int(args.num_episodes, "--num-episodes", low=1)
    check_seed(args.first_seed, "--first-seed")
    for name in ("max_attempts", "max_steps"):
        if getattr(args, name) is not None:
            check_int(getattr(args, name), f"--{name.replace('_', '-')}", low=1)
    if not str(args.out).endswith(".h5"):
        raise ValueError(f"--out {args.out} must end in .h5 (ManiSkill's trajectory files)")
    return _flags_config(args)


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
    "ppo-demos": _resolve_ppo_demos,
}


def resolve_config(args: argparse.Namespace) -> dict:
    """The validated config of the parsed command ``args``, as JSON-able data.

    Examples:
        >>> from torchrl_wamopd.cli.parser import build_parser
        >>> args = build_parser(["opd"]).parse_args(["opd", "--out", "/tmp/o", "--epochs", "2"])
        >>> cfg = resolve_config(args)
        >>> cfg["task"], cfg["mode"], cfg["epochs"]  # the default recipe: one package
        ('PushCube-v1', 'fixed_package', 2)
    """
    return _as_json(_RESOLVERS[args.command](args))
