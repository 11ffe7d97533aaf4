"""The options of every ``wamopd`` command that has a config, derived from its dataclass.

One table per command lists which config fields are flags (and under which option
name); :func:`~torchrl_wamopd.utils.cliargs.add_config_flags` takes each option's
type, arity and help from the dataclass, and
:func:`~torchrl_wamopd.utils.cliargs.resolve_layers` builds the config: the
dataclass defaults, then ``--config FILE.json``, then the flags given on the
command line. Options that are not config fields (``--out``, ``--resume``, ...) are
added here by hand.

Examples:
    >>> import argparse
    >>> from torchrl_wamopd.cli.flags import add_compare_arguments, compare_config_from_args
    >>> args = add_compare_arguments(argparse.ArgumentParser()).parse_args(["--seeds", "3"])
    >>> compare_config_from_args(args).num_seeds
    3
"""

from __future__ import annotations

import argparse

from torchrl_wamopd.cli.flags_base import config_option as _config_option
from torchrl_wamopd.cli.flags_base import flag_names as _names
from torchrl_wamopd.cli.flags_base import is_trajectory_file
from torchrl_wamopd.cli.flags_base import run_control as _run_control
from torchrl_wamopd.cli.flags_ppo import (  # the PPO tables stay readable as flags.*
    PPO_FLAGS,  # noqa: F401
    STUDENT_PPO_FLAGS,  # noqa: F401
    add_ppo_arguments,
    add_student_ppo_arguments,
    ppo_config_from_args,
    student_ppo_config_from_args,
)
from torchrl_wamopd.compare.config import METHODS
from torchrl_wamopd.trainers.config import OPD_RECIPES
from torchrl_wamopd.utils.cliargs import Flag, add_config_flags, resolve_layers

__all__ = [
    "add_compare_arguments",
    "add_eval_arguments",
    "add_opd_arguments",
    "add_ppo_arguments",
    "add_quickstart_arguments",
    "add_release_arguments",
    "add_student_ppo_arguments",
    "compare_config_from_args",
    "opd_config_from_args",
    "ppo_config_from_args",
    "release_config_from_args",
    "student_ppo_config_from_args",
]

# ---------------------------------------------------------------------- flag tables
#: ``wamopd release`` and its stages -> :class:`~torchrl_wamopd.trainers.ReleaseConfig`.
RELEASE_FLAGS = (
    Flag("task", help="ManiSkill task"),
    Flag("demos.num_demos", "--num-demos", help="motion-planner demonstrations"),
    Flag("teacher.teacher_steps", "--teacher-steps", help="flow-matching teacher optimiser steps"),
    Flag(
        "student.student_steps",
        "--student-steps",
        help="consistency-distillation steps (the fixed student budget)",
    ),
    Flag("seed", help="seeds demos order, codec, teacher and student training"),
)

#: ``wamopd opd`` -> :class:`~torchrl_wamopd.trainers.OPDConfig` (under ``--recipe``).
OPD_FLAGS = (
    Flag("task", default="PushCube-v1"),
    Flag("mode", help="OPD mode (default: the recipe's)"),
    Flag("num_trajectories", "--trajectories"),
    Flag("contexts"),
    Flag("epochs"),
    Flag("optim.batch_size", "--batch-size"),
    Flag("optim.lr", "--lr"),
    Flag("rounds"),
    Flag("collect.beta_schedule", "--beta-schedule"),
    Flag("collect.beta0", "--beta0"),
    Flag("label.label_mode", "--label-mode"),
    Flag("label.label_draws", "--label-draws"),
    Flag("optim.ema_decay", "--ema-decay"),
    Flag("label.label_noise_scale", "--label-noise-scale"),
    Flag("label.label_workers", "--label-workers"),
    Flag("collect.act_noise_scale", "--act-noise-scale"),
    Flag("collect.context_source", "--context-source"),
    Flag("seed"),
    Flag("run.logger", "--logger"),
)

#: ``wamopd compare`` -> :class:`~torchrl_wamopd.compare.CompareConfig`.
COMPARE_FLAGS = (
    Flag("task"),
    Flag("release"),
    Flag("num_seeds", "--seeds"),
    Flag("first_seed"),
    Flag("banks"),
    Flag("max_macro_steps"),
    Flag("methods", choices=METHODS),
    Flag("train_seeds"),
    Flag("training.wam_budgets", "--wam-budgets"),
    Flag("opd.num_trajectories", "--opd-trajectories"),
    Flag("opd.contexts", "--opd-contexts"),
    Flag("training.opd_fixed_epochs", "--opd-epochs"),
    Flag("opd.optim.batch_size", "--opd-batch-size"),
    Flag("opd.optim.lr", "--opd-lr"),
    Flag("opd.screening.calibration_trajectories", "--opd-calibration"),
    Flag("opd_recipe", choices=tuple(sorted(OPD_RECIPES))),
    Flag(
        "opd.collect.beta_schedule", "--beta-schedule", choices=("none", "constant", "exponential")
    ),
    Flag("opd.collect.beta0", "--beta0"),
    Flag("ppo_student.reward", "--ppo-student-reward", choices=("dense", "sparse")),
    Flag("ppo_student.update.lr", "--ppo-student-lr"),
    Flag("training.ppo_budgets", "--ppo-budgets"),
    Flag("ppo_scratch.total_frames", "--ppo-frames"),
    Flag("training.ppo_points", "--ppo-points"),
    Flag("ppo_scratch.frames_per_batch", "--ppo-frames-per-batch"),
    Flag("ppo_scratch.update.num_minibatches", "--ppo-minibatches"),
    Flag("training.num_threads", "--threads"),
    Flag("eval_workers", "--workers"),
    Flag("cache_dir", "--cache"),
)


#: ``wamopd eval`` -> :class:`~torchrl_wamopd.workflow_config.EvalConfig`.
EVAL_FLAGS = (
    Flag("task"),
    Flag(
        "release", help="release folder or packaged release name (default: the task's packaged one)"
    ),
    Flag("adapters", help="NAME=PATH of OPD adapters (safetensors)"),
    Flag("num_seeds", "--seeds"),
    Flag("first_seed"),
    Flag("split"),
    Flag("banks"),
    Flag("max_macro_steps"),
    Flag("noise_scales"),
    Flag(
        "randomize",
        help="randomise every scene from its scene seed: 'default' (the task's "
        "factors) and/or FACTOR=V,...,seed=S (docs/randomized_eval.md)",
    ),
    Flag(
        "tasks",
        help="tasks to evaluate, each reported on its own (default: every task "
        "of a multi-task release, else --task)",
    ),  # fmt: skip
)

#: ``wamopd quickstart`` -> :class:`~torchrl_wamopd.workflow_config.QuickstartConfig`; the
#: OPD flags (:data:`QUICKSTART_OPD_FLAGS`) set its ``opd`` section.
QUICKSTART_FLAGS = (
    Flag("task"),
    Flag(
        "release", help="release folder or packaged release name (default: the task's packaged one)"
    ),
    Flag("mode"),
    Flag("num_seeds", "--seeds", help="held-out scene seeds (x banks)"),
    Flag("banks"),
    Flag("recipe"),
    Flag("max_macro_steps"),
    Flag("screen", "--no-screen", negate=True, help="skip screening"),
)
QUICKSTART_OPD_FLAGS = (
    Flag("contexts", help="OPDConfig.contexts (default: the recipe's)"),
    Flag(
        "num_trajectories",
        "--trajectories",
        help="OPDConfig.num_trajectories (default: whole episodes of --max-macro-steps)",
    ),  # fmt: skip
    Flag("epochs", help="OPDConfig.epochs (default: the recipe's)"),
)


# ---------------------------------------------------------------------- release
def add_release_arguments(parser: argparse.ArgumentParser, *, demos: bool = True):
    """The ``ReleaseConfig`` options of ``wamopd release`` and its stages (``--out`` aside)."""
    from torchrl_wamopd.trainers.release_config import ReleaseConfig

    _config_option(parser, "ReleaseConfig")
    add_config_flags(parser, ReleaseConfig, RELEASE_FLAGS)
    if demos:
        parser.add_argument("--demos", default=None, metavar="PATH",
                            help="folder of demonstrations, or a ManiSkill trajectory file "
                                 "(.h5 beside its .json) whose episodes replace the motion "
                                 "planner (sets demos.demo_file)")  # fmt: skip
    return parser


def release_config_from_args(args: argparse.Namespace):
    """The :class:`~torchrl_wamopd.trainers.ReleaseConfig` of parsed release options.

    ``--demos FILE.h5`` (a ManiSkill trajectory file) sets ``demos.demo_file``, over
    the ``--config`` file's.

    Examples:
        >>> import argparse
        >>> p = add_release_arguments(argparse.ArgumentParser())
        >>> release_config_from_args(p.parse_args(["--demos", "push.h5"])).demos.demo_file
        'push.h5'
    """
    from torchrl_wamopd.trainers.release_config import ReleaseConfig

    demos = getattr(args, "demos", None)
    over = {"demos.demo_file": str(demos)} if is_trajectory_file(demos) else None
    return resolve_layers(ReleaseConfig, args, _names(RELEASE_FLAGS), over=over)


# ---------------------------------------------------------------------- OPD
def add_opd_arguments(parser: argparse.ArgumentParser):
    """The ``wamopd opd`` options (``--out`` and ``--resume`` included).

    Examples:
        >>> import argparse
        >>> args = add_opd_arguments(argparse.ArgumentParser()).parse_args(
        ...     ["--out", "/tmp/o", "--recipe", "paper"])
        >>> cfg = opd_config_from_args(args)
        >>> cfg.task, cfg.mode, cfg.optim.lr
        ('PushCube-v1', 'fixed_package', 2e-05)
        >>> args = add_opd_arguments(argparse.ArgumentParser()).parse_args(
        ...     ["--out", "/tmp/o", "--task", "DrawSVG-v1"])
        >>> cfg = opd_config_from_args(args)
        >>> args.recipe, cfg.mode, cfg.num_trajectories, cfg.contexts, cfg.collect.act_noise_scale
        ('default', 'fixed_package', 48, 960, None)
    """
    from torchrl_wamopd.trainers.config import OPD_RECIPES, OPDConfig

    _config_option(parser, "OPDConfig")
    parser.add_argument("--recipe", default=None, choices=sorted(OPD_RECIPES),
                        help="named OPD recipe under --config and the flags: 'default' (the "
                             "same for every task) or 'paper' (the paper's protocol); any "
                             "other setting is an OPDConfig JSON file for --config "
                             "(default: default)")  # fmt: skip
    parser.add_argument(
        "--release",
        default=None,
        help="release folder or packaged release name (default: the task's packaged one)",
    )
    add_config_flags(parser, OPDConfig, OPD_FLAGS)
    parser.add_argument("--no-screen", dest="no_screen", action="store_true",
                        help="no screening roll-outs: the last iteration is the selected "
                             "checkpoint, and only training costs env steps")  # fmt: skip
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument("--out", required=True, help="output folder")
    return parser


def opd_config_from_args(args: argparse.Namespace):
    """The OPD config: flag defaults < ``--recipe`` < ``--config`` < the flags passed.

    Without ``--recipe`` the recipe is ``"default"``
    (:data:`~torchrl_wamopd.trainers.DEFAULT_RECIPE`). Its ``act_noise_scale=None``
    (the release card's student temperature) stays ``None`` here; the workflow that
    loads the release resolves it (:meth:`~torchrl_wamopd.trainers.OPDConfig.resolved`).

    Unless ``--trajectories`` or the ``--config`` file sets ``num_trajectories``, or the
    recipe pins its own for the run's contexts
    (:func:`~torchrl_wamopd.trainers.config.recipe_trajectories`: the default's 48 x 20
    = 960 on every task), the trajectories become whole episodes of the release's horizon
    (:func:`~torchrl_wamopd.workflows.opd_trajectories`; the same at 20 macro-steps),
    e.g. 3 x 62 = 186 contexts per round on DrawSVG-v1 under ``--recipe paper``.
    ``--no-screen`` empties ``screening_seeds`` after all of them.

    Examples:
        >>> import argparse
        >>> p = add_opd_arguments(argparse.ArgumentParser())
        >>> cfg = opd_config_from_args(p.parse_args(["--out", "/tmp/o", "--no-screen"]))
        >>> cfg.screening.screening_seeds, cfg.epochs
        ((), 10)
    """
    from dataclasses import replace

    from torchrl_wamopd.trainers.config import OPD_RECIPES, OPDConfig, recipe_trajectories
    from torchrl_wamopd.utils.cliargs import read_config_file

    if args.recipe is None:
        args.recipe = "default"
    recipe = OPD_RECIPES[args.recipe]
    cfg = resolve_layers(OPDConfig, args, _names(OPD_FLAGS), recipe=recipe)
    if getattr(args, "no_screen", False):
        cfg = replace(cfg, screening=replace(cfg.screening, screening_seeds=()))
    explicit = getattr(args, "_explicit", None)
    typed = args.trajectories is not None and (explicit is None or "trajectories" in explicit)
    path = getattr(args, "config", None)
    if typed or (path and "num_trajectories" in read_config_file(path, OPDConfig)):
        return cfg
    if recipe_trajectories(recipe, cfg.contexts) is not None:  # the recipe's own package
        return cfg
    from torchrl_wamopd.releases import release_card, release_horizon
    from torchrl_wamopd.workflows import opd_trajectories

    try:
        card = release_card(cfg.task, path=getattr(args, "release", None))
    except FileNotFoundError:  # no release to read a horizon from: OPD itself says so
        return cfg
    return replace(cfg, **opd_trajectories(release_horizon(card), contexts=cfg.contexts))


# ---------------------------------------------------------------------- compare
def add_compare_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``wamopd compare`` / ``examples/compare_opd_vs_ppo.py``.

    Examples:
        >>> import argparse
        >>> from torchrl_wamopd.compare import METHODS
        >>> p = add_compare_arguments(argparse.ArgumentParser())
        >>> args = p.parse_args(["--seeds", "2", "--wam-budgets", "1280", "--ppo-frames", "4000"])
        >>> cfg = compare_config_from_args(args)
        >>> cfg.num_seeds, cfg.training.wam_budgets, cfg.ppo_scratch.total_frames
        (2, (1280,), 4000)
        >>> set(cfg.methods) < set(METHODS), cfg.to_dict()["schema"]
        (True, 'torchrl_wamopd.compare_config/v2')
    """
    from torchrl_wamopd.compare.config import CompareConfig

    _config_option(parser, "CompareConfig")
    add_config_flags(parser, CompareConfig, COMPARE_FLAGS)
    parser.add_argument("--seed", type=int, default=None,
                        help="one training seed (--train-seeds SEED)")  # fmt: skip
    parser.add_argument("--no-opd-screen", dest="no_opd_screen", action="store_true",
                        help="OPD without screening selection (opd.screening_seeds empty)")  # fmt: skip
    parser.add_argument("--opd-screening-scenes", type=int, default=None, metavar="N",
                        help="screening scenes per OPD run: the first N screening seeds "
                             "(default: OPDConfig's 10)")  # fmt: skip
    parser.add_argument("--opd-config", dest="opd_config", default=None, metavar="FILE",
                        help="an OPDConfig JSON file (e.g. an OPD recipe file): the opd "
                             "section's fields over --opd-recipe (default: default) and the "
                             "--config file's; the --opd-* flags still win")  # fmt: skip
    parser.add_argument("--refs-only", action="store_true",
                        help="evaluate only the teacher and the released student (e.g. to fill "
                             "--cache before several comparisons run side by side)")  # fmt: skip
    _run_control(parser, "outputs/compare", resume=None)
    return parser


def compare_config_from_args(args: argparse.Namespace):
    """The :class:`~torchrl_wamopd.compare.CompareConfig` of :func:`add_compare_arguments`.

    Flag defaults < ``--config`` < ``--opd-config FILE`` (``OPDConfig`` fields of the
    ``opd`` section; the recipe under it is ``default`` unless one is named),
    ``--no-opd-screen`` / ``--opd-screening-scenes`` (``opd.screening_seeds``) and
    ``--seed`` (one training seed) < the flags passed. The ``--opd-*`` flags set fields of
    the ``opd`` section, the ``--ppo-*`` ones of the PPO sections and ``training``.

    Examples:
        >>> import argparse, json, tempfile
        >>> path = tempfile.mkdtemp() + "/act.json"
        >>> _ = open(path, "w").write(json.dumps({"act_noise_scale": 0.4}))
        >>> p = add_compare_arguments(argparse.ArgumentParser())
        >>> cfg = compare_config_from_args(p.parse_args(["--opd-config", path]))
        >>> cfg.opd_recipe, cfg.opd.contexts, cfg.opd.collect.act_noise_scale
        ('default', 960, 0.4)
    """
    from dataclasses import replace

    from torchrl_wamopd.compare.config import CompareConfig
    from torchrl_wamopd.trainers.config import OPDConfig
    from torchrl_wamopd.utils.checks import screening_seeds
    from torchrl_wamopd.utils.cliargs import read_config_file

    above = {}
    path = getattr(args, "opd_config", None)
    if path:  # an OPD recipe file: the opd section's fields over the --config file's
        above.update({f"opd.{k}": v for k, v in read_config_file(path, OPDConfig).items()})
        named = getattr(args, "config", None) and read_config_file(args.config, CompareConfig)
        if args.opd_recipe is None and not (named or {}).get("opd_recipe"):
            above["opd_recipe"] = "default"  # a recipe file's fields go over the default
    if getattr(args, "no_opd_screen", False):
        above["opd.screening.screening_seeds"] = ()
    elif getattr(args, "opd_screening_scenes", None) is not None:
        above["opd.screening.screening_seeds"] = screening_seeds(args.opd_screening_scenes)
    if getattr(args, "seed", None) is not None:
        above["train_seeds"] = (args.seed,)
    cfg = resolve_layers(CompareConfig, args, _names(COMPARE_FLAGS), over=above)
    if getattr(args, "refs_only", False):
        cfg = replace(cfg, methods=())  # ``methods`` may differ on a rerun of the folder
    return cfg


# ---------------------------------------------------------------------- eval, quickstart
def add_eval_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``wamopd eval`` options: :data:`EVAL_FLAGS`, ``--config`` and run control.

    Examples:
        >>> import argparse
        >>> args = add_eval_arguments(argparse.ArgumentParser()).parse_args(
        ...     ["--out", "/tmp/e", "--seeds", "3", "--split", "screening"])
        >>> args.seeds, args.split, args.banks, args.workers
        (3, 'screening', None, 1)
    """
    from torchrl_wamopd.workflow_config import EvalConfig

    _config_option(parser, "EvalConfig")
    add_config_flags(parser, EvalConfig, EVAL_FLAGS)
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--workers", type=int, default=1, help="evaluation worker processes")
    parser.add_argument("--video", type=int, default=0, metavar="N",
                        help="write an mp4 per policy for each of the first N units (real "
                             "frames beside the decoded plan) into OUT/videos")  # fmt: skip
    parser.add_argument("--cache", default=None, metavar="DIR",
                        help="reuse the teacher's and the released student's per-unit "
                             "outcomes from earlier evaluations on this machine (stored in "
                             "DIR)")  # fmt: skip
    return parser


def add_quickstart_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``wamopd quickstart`` options: :data:`QUICKSTART_FLAGS`, the OPD flags, the files.

    Examples:
        >>> import argparse
        >>> args = add_quickstart_arguments(argparse.ArgumentParser()).parse_args(
        ...     ["--no-screen", "--epochs", "1", "--opd-config", "recipe.json"])
        >>> args.no_screen, args.epochs, args.opd_config, args.out
        (False, 1, 'recipe.json', 'outputs/quickstart')
    """
    from torchrl_wamopd.trainers.config import OPDConfig
    from torchrl_wamopd.workflow_config import QuickstartConfig

    _config_option(parser, "QuickstartConfig")
    parser.add_argument("--opd-config", dest="opd_config", default=None, metavar="FILE",
                        help="an OPDConfig JSON file (e.g. an OPD recipe file) over --recipe "
                             "and the --config file's opd section; --contexts / --trajectories "
                             "/ --epochs still win")  # fmt: skip
    add_config_flags(parser, QuickstartConfig, QUICKSTART_FLAGS)
    add_config_flags(parser, OPDConfig, QUICKSTART_OPD_FLAGS)
    parser.add_argument("--out", default="outputs/quickstart", help="output folder")
    parser.add_argument("--workers", type=int, default=1, help="evaluation worker processes")
    return parser
