"""The ``wamopd`` argument parser, built one sub-command at a time.

Listing the sub-commands needs only their names and one-line helps (:data:`COMMANDS`);
a sub-command's options come from its config dataclass (:mod:`torchrl_wamopd.cli.flags`),
whose modules import without torch. :func:`build_parser` gives full options only to
the commands asked for and lists the others, so ``wamopd --help`` and
``wamopd <command> --help`` load no model code: a command's body
(:mod:`torchrl_wamopd.cli.commands`) and its dependencies are imported when it runs.

Examples:
    >>> parser = build_parser(["opd"])
    >>> parser.parse_args(["opd", "--out", "/tmp/o"]).command
    'opd'
    >>> requested_commands(["--help"]), requested_commands(["eval", "--help"])
    ([], ['eval'])
"""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable, Iterable, Sequence

__all__ = ["COMMANDS", "GUARDED", "build_parser", "requested_commands"]

#: Every sub-command and its one-line help, in the order ``wamopd --help`` lists them.
COMMANDS: dict[str, str] = {
    "smoke": "roll out a ManiSkill task with random actions",
    "demos": "generate motion-planner demonstrations",
    "train-codec": "fit the frame codec on demonstrations",
    "train-teacher": "flow-matching teacher on demonstrations",
    "distill-student": "consistency-distil the one-step student",
    "release": "demos -> codec -> teacher -> student -> model card",
    "opd": "on-policy distillation of a released student",
    "eval": "exact-paired evaluation on held-out seeds x noise banks",
    "quickstart": "released pair -> OPD -> paired evaluation -> report",
    "compare": "OPD vs PPO at matched env-step budgets (paired eval)",
    "ppo": "PPO from scratch on state observations",
    "ppo-student": "PPO post-training of a released student",
    "ppo-demos": "a state PPO expert's successful episodes as a ManiSkill trajectory file",
}

#: Commands whose ``--out`` is refused when another config wrote it (``release`` reuses
#: the stages of an earlier config by design; ``compare`` checks its own record).
GUARDED = ("train-codec", "train-teacher", "distill-student", "opd", "eval", "quickstart",
           "ppo", "ppo-student")  # fmt: skip


def _run(body: str, args: argparse.Namespace) -> int:
    """Run ``torchrl_wamopd.cli.commands.<body>`` (imported only now)."""
    from torchrl_wamopd.cli import commands

    return getattr(commands, body)(args)


def _body(name: str) -> Callable[[argparse.Namespace], int]:
    """The ``func`` default of a sub-command: its body in :mod:`~torchrl_wamopd.cli.commands`."""
    return functools.partial(_run, name)


# ---------------------------------------------------------------------- sub-commands
def _smoke(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="PickCube-v1")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--out", default="outputs/smoke")
    p.set_defaults(func=_body("_cmd_smoke"))


def _release_stage(body: str, *, demos: bool = True, codec: bool = False, teacher: bool = False):
    """The builder of ``release`` or one of its stages (``demos=False``: ``wamopd demos``)."""

    def build(p: argparse.ArgumentParser) -> None:
        from torchrl_wamopd.cli.flags import add_release_arguments

        add_release_arguments(p, demos=demos)
        if codec:
            p.add_argument("--codec", required=True, help="codec folder (train-codec's out/codec)")
        if teacher:
            p.add_argument("--teacher", required=True, help="teacher folder")
        p.add_argument("--out", required=True)
        p.set_defaults(func=_body(body))

    return build


def _ppo_demos(p: argparse.ArgumentParser) -> None:
    p.add_argument("--expert", required=True, help="a `wamopd ppo` run folder or its checkpoint.pt")
    p.add_argument("--num-episodes", type=int, required=True, help="successful episodes to keep")
    p.add_argument("--first-seed", type=int, default=0, help="first demo-split scene seed tried")
    p.add_argument("--max-attempts", type=int, default=None,
                   help="episodes tried at most (default: 4 x num-episodes + 10)")  # fmt: skip
    p.add_argument("--max-steps", type=int, default=None, help="control steps per episode")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file pair")
    p.add_argument("--out", required=True, help="the .h5 to write (its .json beside it)")
    p.set_defaults(func=_body("_cmd_ppo_demos"))


def _opd(p: argparse.ArgumentParser) -> None:
    from torchrl_wamopd.cli.flags import add_opd_arguments

    add_opd_arguments(p)
    p.set_defaults(func=_body("_cmd_opd"))


def _from_flags(adder: str, body: str):
    """The builder of a command whose options are all in :mod:`~torchrl_wamopd.cli.flags`."""

    def build(p: argparse.ArgumentParser) -> None:
        from torchrl_wamopd.cli import flags

        getattr(flags, adder)(p)
        p.set_defaults(func=_body(body))

    return build


_BUILDERS: dict[str, Callable[[argparse.ArgumentParser], None]] = {
    "smoke": _smoke,
    "demos": _release_stage("_cmd_demos", demos=False),
    "train-codec": _release_stage("_cmd_train_codec"),
    "train-teacher": _release_stage("_cmd_train_teacher", codec=True),
    "distill-student": _release_stage("_cmd_distill_student", codec=True, teacher=True),
    "release": _release_stage("_cmd_release"),
    "opd": _opd,
    "eval": _from_flags("add_eval_arguments", "_cmd_eval"),
    "quickstart": _from_flags("add_quickstart_arguments", "_cmd_quickstart"),
    "compare": _from_flags("add_compare_arguments", "_cmd_compare"),
    "ppo": _from_flags("add_ppo_arguments", "_cmd_ppo"),
    "ppo-student": _from_flags("add_student_ppo_arguments", "_cmd_ppo_student"),
    "ppo-demos": _ppo_demos,
}


# ---------------------------------------------------------------------- parser
def requested_commands(argv: Sequence[str]) -> list[str]:
    """The sub-command ``argv`` names (``[]``: none, e.g. ``wamopd --help``).

    The top-level parser has no option but ``--help``, so the first word that is not
    an option is the command.
    """
    for word in argv:
        if not word.startswith("-"):
            return [word] if word in COMMANDS else []
    return []


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser of ``wamopd`` (one sub-parser per sub-command).

    Args:
        commands: the sub-commands that get their options (default: all of them); the
            others are listed, with their help, but parse nothing. ``wamopd`` builds
            only the command it runs, which keeps ``--help`` from importing the rest.
    """
    built = list(COMMANDS) if commands is None else list(commands)
    unknown = sorted(set(built) - set(COMMANDS))
    if unknown:
        raise ValueError(f"unknown wamopd commands {unknown}; known: {list(COMMANDS)}")
    parser = argparse.ArgumentParser(
        prog="wamopd",
        description="on-policy distillation of World Action Models on ManiSkill3 "
        "(each command has --help)",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help_text in COMMANDS.items():
        if name not in built:
            sub.add_parser(name, help=help_text, add_help=False)
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        _BUILDERS[name](p)
        p.add_argument(
            "--print-config",
            dest="print_config",
            action="store_true",
            help="print the resolved config as JSON and exit (writes nothing)",
        )
        if name in GUARDED:
            p.add_argument(
                "--overwrite",
                action="store_true",
                help="write into an --out folder that another config wrote",
            )
    return parser
