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

``wamopd --help`` and ``wamopd <command> --help`` import no model code: the parser
(:mod:`~torchrl_wamopd.cli.parser`) builds only the command asked for, from torch-free
config modules; the command's body (:mod:`~torchrl_wamopd.cli.commands`) and its config
resolution (:mod:`~torchrl_wamopd.cli.resolve`) load when it runs.

Examples:
    >>> from torchrl_wamopd.cli import build_parser
    >>> build_parser().parse_args(["smoke", "--out", "/tmp/x"]).command
    'smoke'
    >>> build_parser().parse_args(["opd", "--task", "PushCube-v1", "--out", "/tmp/o"]).recipe is None
    True
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from torchrl_wamopd.cli.parser import COMMANDS, build_parser, requested_commands
from torchrl_wamopd.utils.lazy import lazy_exports

lazy_exports(__name__, {"torchrl_wamopd.cli.resolve": ("resolve_config",)})

__all__ = ["COMMANDS", "build_parser", "main", "resolve_config"]


#: Errors the project raises to refuse bad input (a flag, a file, a value).
_REFUSALS = (ValueError, KeyError, TypeError, FileNotFoundError, FileExistsError)
_PACKAGE = Path(__file__).resolve().parent.parent


def _raised_by_the_project(exc: BaseException) -> bool:
    """Whether ``exc`` is a refusal raised by this package's own code (not a dependency's)."""
    if not isinstance(exc, _REFUSALS):
        return False
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return tb is not None and Path(tb.tb_frame.f_code.co_filename).resolve().is_relative_to(
        _PACKAGE
    )


def refusal_line(exc: BaseException, command: str | None = None) -> str:
    """The one line ``wamopd`` prints for a refusal: the command, then the message.

    Examples:
        >>> refusal_line(ValueError("--seeds must be >= 1, got 0"), "eval")
        'wamopd eval: error: --seeds must be >= 1, got 0'
        >>> print(refusal_line(KeyError("no 'task' entry in cfg.json")))
        wamopd: error: no 'task' entry in cfg.json
    """
    msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
    where = f"wamopd {command}" if command else "wamopd"
    return f"{where}: error: {' '.join(str(msg).split())}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``wamopd`` console script.

    Parses with only the named command's options, resolves and validates its config,
    then (unless ``--print-config``) checks the output folder and runs the command.

    Called without ``argv`` (the console script), a refusal raised by the project
    (bad flag value, file or config) prints one line naming it and returns 2; ``--debug``
    anywhere on the line, or ``WAMOPD_DEBUG=1``, keeps the traceback, and an unexpected
    error (one raised inside a dependency) always shows it. Called with a list (from
    Python or a test), errors propagate as raised.
    """
    if argv is not None:
        return _run(list(argv))
    argv = sys.argv[1:]
    debug = "--debug" in argv or os.environ.get("WAMOPD_DEBUG", "") not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    try:
        return _run(argv)
    except _REFUSALS as exc:
        if debug or not _raised_by_the_project(exc):
            raise
        command = next((a for a in argv if a in COMMANDS), None)
        print(refusal_line(exc, command), file=sys.stderr)
        return 2


def _run(argv: list[str]) -> int:
    parser = build_parser(requested_commands(argv))
    args = parser.parse_args(argv)  # exits here for --help and for bad flags

    from torchrl_wamopd.cli.commands import _print
    from torchrl_wamopd.cli.resolve import guard_out, resolve_config
    from torchrl_wamopd.utils.cliargs import explicit_dests
    from torchrl_wamopd.utils.gc_freeze import freeze_long_lived

    args._explicit = explicit_dests(parser, argv)
    args._resolved = resolve_config(args)  # raises before anything is written
    if args.print_config:
        _print(args._resolved)
        return 0
    guard_out(args, args._resolved)
    freeze_long_lived()  # ManiSkill's per-scene gc.collect() then skips the imports
    return int(args.func(args) or 0)
