"""The ``wamopd`` command line.

Sub-commands (each has ``--help``; each writes its config, logs and results to ``--out``):

* ``demos``, ``train-codec``, ``train-teacher``, ``distill-student``: the release stages;
* ``release``: all of them in order, plus screening and a model card;
* ``opd``: on-policy distillation of a released student (fixed package or iterative);
* ``eval``: exact-paired evaluation of released / adapted models;
* ``ppo``, ``ppo-student``: the PPO baselines;
* ``quickstart``: released pair -> OPD -> paired evaluation -> report;
* ``compare``: OPD vs PPO (post-training and from scratch) at matched env-step budgets;
* ``smoke``: a ManiSkill roll-out with random actions (checks the simulator).

A command's config is resolved as: the flags' defaults, then ``--config FILE.json``
(the whole config, where a command has one), then the flags given on the command line.
``--print-config`` prints the resolved config as JSON and exits; nothing is written.
Everything is validated before anything is written, and an output folder written with
another config is refused unless ``--overwrite`` is given.

Examples:
    >>> from torchrl_wamopd.cli import build_parser
    >>> build_parser().parse_args(["smoke", "--out", "/tmp/x"]).command
    'smoke'
    >>> build_parser().parse_args(["opd", "--task", "PushCube-v1", "--out", "/tmp/o"]).recipe is None
    True
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_wamopd.cli.commands import (
    _NOT_CONFIG,
    _check_banks,
    _check_max_macro_steps,
    _cmd_compare,
    _cmd_demos,
    _cmd_distill_student,
    _cmd_eval,
    _cmd_opd,
    _cmd_ppo,
    _cmd_ppo_student,
    _cmd_quickstart,
    _cmd_release,
    _cmd_smoke,
    _cmd_train_codec,
    _cmd_train_teacher,
    _print,
)
from torchrl_wamopd.cli.flags import (
    add_compare_arguments,
    add_opd_arguments,
    add_ppo_arguments,
    add_release_arguments,
    add_student_ppo_arguments,
    compare_config_from_args,
    opd_config_from_args,
    ppo_config_from_args,
    release_config_from_args,
    student_ppo_config_from_args,
)
from torchrl_wamopd.utils.checks import check_float, check_int, check_seed, check_seeds
from torchrl_wamopd.utils.cliargs import explicit_dests
from torchrl_wamopd.utils.gc_freeze import freeze_long_lived
from torchrl_wamopd.utils.io import read_json

# ---------------------------------------------------------------------- helpers


def _as_json(obj):
    """``obj`` as JSON would give it back (tuples become lists)."""
    return json.loads(json.dumps(obj, default=str))


def _flags_config(args: argparse.Namespace) -> dict:
    """The config of a command without a config class: its flags, less run control."""
    return {k: v for k, v in vars(args).items() if k not in _NOT_CONFIG and not k.startswith("_")}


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


def _guard_out(args: argparse.Namespace, resolved: dict) -> None:
    """Refuse an output folder written with another config (unless ``--overwrite``)."""
    if args.command not in _GUARDED or getattr(args, "out", None) is None:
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


# ---------------------------------------------------------------------- smoke


# ---------------------------------------------------------------------- release stages


# ---------------------------------------------------------------------- OPD / eval


# ---------------------------------------------------------------------- resolved configs
#: Commands whose ``--out`` is refused when another config wrote it (``release`` reuses
#: the stages of an earlier config by design; ``compare`` checks its own record).
_GUARDED = ("train-codec", "train-teacher", "distill-student", "opd", "eval", "quickstart",
            "ppo", "ppo-student")  # fmt: skip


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
    return release_config_from_args(args).to_dict()


def _resolve_opd(args) -> dict:
    _check_inputs(args)
    return opd_config_from_args(args).to_dict()


def _resolve_eval(args) -> dict:
    from torchrl_wamopd.cli.commands import eval_split

    _check_inputs(args)
    check_int(args.seeds, "--seeds", low=1)
    check_int(args.first_seed, "--first-seed", low=0)
    split = eval_split(args.split)
    base = split.start + args.first_seed
    check_seeds(range(base, base + args.seeds), f"{args.split} eval seeds", split=split)
    _check_banks(args.banks)
    _check_max_macro_steps(args.max_macro_steps)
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
    _check_banks(args.banks)
    _check_max_macro_steps(args.max_macro_steps)
    for flag in ("contexts", "trajectories", "epochs"):
        if getattr(args, flag) is not None:
            check_int(getattr(args, flag), f"--{flag}", low=1)
    return _flags_config(args)


def _resolve_ppo(args) -> dict:
    return ppo_config_from_args(args).to_dict()


def _resolve_ppo_student(args) -> dict:
    _check_inputs(args)
    return student_ppo_config_from_args(args).to_dict()


def _resolve_compare(args) -> dict:
    return compare_config_from_args(args).to_dict()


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
        >>> args = build_parser().parse_args(["opd", "--out", "/tmp/o", "--epochs", "2"])
        >>> cfg = resolve_config(args)
        >>> cfg["task"], cfg["mode"], cfg["epochs"]  # the default recipe is iterative
        ('PushCube-v1', 'iterative', 2)
    """
    return _as_json(_RESOLVERS[args.command](args))


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``wamopd`` (one sub-parser per sub-command)."""
    from torchrl_wamopd.trainers.config import DEFAULT_RECIPE, OPD_RECIPES

    parser = argparse.ArgumentParser(prog="wamopd", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    smoke = sub.add_parser("smoke", help="roll out a ManiSkill task with random actions")
    smoke.add_argument("--task", default="PickCube-v1")
    smoke.add_argument("--steps", type=int, default=20)
    smoke.add_argument("--seed", type=int, default=0)
    smoke.add_argument("--image-size", type=int, default=64)
    smoke.add_argument("--out", default="outputs/smoke")
    smoke.set_defaults(func=_cmd_smoke)

    p = sub.add_parser("demos", help="generate motion-planner demonstrations")
    add_release_arguments(p, demos=False)
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_demos)

    p = sub.add_parser("train-codec", help="fit the frame codec on demonstrations")
    add_release_arguments(p)
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_train_codec)

    p = sub.add_parser("train-teacher", help="flow-matching teacher on demonstrations")
    add_release_arguments(p)
    p.add_argument("--codec", required=True, help="codec folder (train-codec's out/codec)")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_train_teacher)

    p = sub.add_parser("distill-student", help="consistency-distil the one-step student")
    add_release_arguments(p)
    p.add_argument("--codec", required=True)
    p.add_argument("--teacher", required=True, help="teacher folder")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_distill_student)

    p = sub.add_parser("release", help="demos -> codec -> teacher -> student -> model card")
    add_release_arguments(p)
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_release)

    p = sub.add_parser("opd", help="on-policy distillation of a released student")
    add_opd_arguments(p)
    p.set_defaults(func=_cmd_opd)

    p = sub.add_parser("eval", help="exact-paired evaluation on held-out seeds x noise banks")
    p.add_argument("--task", default="PushCube-v1")
    p.add_argument("--release", default=None)
    p.add_argument("--adapters", nargs="*", help="NAME=PATH of OPD adapters (safetensors)")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", dest="first_seed", type=int, default=0,
                   help="offset into the split's scene seeds")  # fmt: skip
    p.add_argument("--split", default="heldout", choices=["heldout", "screening"],
                   help="held-out scenes (1000000 on) or screening scenes (900000 on, for "
                        "choices such as --noise-scales that must not see held-out ones)")  # fmt: skip
    p.add_argument("--banks", type=int, nargs="+", default=[0, 1])
    p.add_argument("--max-macro-steps", dest="max_macro_steps", type=int, default=None,
                   help="episode length in macro-steps (default: the release's horizon)")  # fmt: skip
    p.add_argument("--out", required=True)
    p.add_argument("--workers", type=int, default=1, help="evaluation worker processes")
    p.add_argument("--video", type=int, default=0, metavar="N",
                   help="write an mp4 per policy for each of the first N units (real frames "
                        "beside the decoded plan) into OUT/videos")  # fmt: skip
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="reuse the teacher's and the released student's per-unit outcomes "
                        "from earlier evaluations on this machine (stored in DIR)")  # fmt: skip
    p.add_argument("--noise-scales", dest="noise_scales", type=float, nargs="+", default=None,
                   metavar="S", help="also evaluate the released student and every --adapters "
                   "student at these deployment temperatures (the noise times S; 0: the "
                   "deterministic solve), named NAME@S; the teacher stays at 1")  # fmt: skip
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("quickstart", help="released pair -> OPD -> paired evaluation -> report")
    p.add_argument("--task", default="PushCube-v1")
    p.add_argument("--release", default=None)
    p.add_argument("--mode", default=None, choices=["fixed_package", "iterative", "both"],
                   help="OPD mode (default: the recipe's)")  # fmt: skip
    p.add_argument("--seeds", type=int, default=10, help="held-out scene seeds (x banks)")
    p.add_argument("--banks", type=int, nargs="+", default=[0, 1])
    p.add_argument("--recipe", default=None, choices=sorted(OPD_RECIPES),
                   help=f"named OPD recipe (default: the task's, {DEFAULT_RECIPE} unless "
                        f"TASK_RECIPES names one)")  # fmt: skip
    p.add_argument("--contexts", type=int, default=None)
    p.add_argument("--trajectories", type=int, default=None)
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--max-macro-steps", dest="max_macro_steps", type=int, default=None,
                   help="episode length in macro-steps (default: the release's horizon)")  # fmt: skip
    p.add_argument("--no-screen", dest="no_screen", action="store_true", help="skip screening")
    p.add_argument("--out", default="outputs/quickstart")
    p.add_argument("--workers", type=int, default=1, help="evaluation worker processes")
    p.set_defaults(func=_cmd_quickstart)

    p = sub.add_parser("compare", help="OPD vs PPO at matched env-step budgets (paired eval)")
    add_compare_arguments(p)
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("ppo", help="PPO from scratch on state observations")
    add_ppo_arguments(p)
    p.set_defaults(func=_cmd_ppo)
    p = sub.add_parser("ppo-student", help="PPO post-training of a released student")
    add_student_ppo_arguments(p)
    p.set_defaults(func=_cmd_ppo_student)
    for name, p in sub.choices.items():
        p.add_argument(
            "--print-config",
            dest="print_config",
            action="store_true",
            help="print the resolved config as JSON and exit (writes nothing)",
        )
        if name in _GUARDED:
            p.add_argument(
                "--overwrite",
                action="store_true",
                help="write into an --out folder that another config wrote",
            )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``wamopd`` console script.

    Resolves and validates the command's config, then (unless ``--print-config``)
    checks the output folder and runs the command.
    """
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args._explicit = explicit_dests(parser, argv)
    args._resolved = resolve_config(args)  # raises before anything is written
    if args.print_config:
        _print(args._resolved)
        return 0
    _guard_out(args, args._resolved)
    freeze_long_lived()  # ManiSkill's per-scene gc.collect() then skips the imports
    return int(args.func(args) or 0)
