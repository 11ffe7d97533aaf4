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

import sys

from torchrl_wamopd.cli.parser import COMMANDS, build_parser, requested_commands
from torchrl_wamopd.utils.lazy import lazy_exports

lazy_exports(__name__, {"torchrl_wamopd.cli.resolve": ("resolve_config",)})

__all__ = ["COMMANDS", "build_parser", "main", "resolve_config"]


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``wamopd`` console script.

    Parses with only the named command's options, resolves and validates its config,
    then (unless ``--print-config``) checks the output folder and runs the command.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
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
