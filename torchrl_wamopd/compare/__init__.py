"""OPD against PPO at matched env-step budgets, evaluated exactly paired.

Methods, all starting from the task's release (``torchrl_wamopd/released/<task>``):

* ``opd_fixed``: the paper's recipe, one fixed package (8 student trajectories,
  160 labelled contexts, 3 epochs = 120 optimiser steps, screening selection);
* ``opd_iterative``: rounds of fresh collection + labelling + 1 epoch, DAgger
  beta mixing, aggregated; one run, its screening-selected checkpoint after
  every budget's number of rounds;
* ``off_policy_teacher`` / ``off_policy_demos`` (off-policy distillation, not in
  :data:`DEFAULT_METHODS`): ``opd_iterative``'s run -- the same adapters, optimiser,
  teacher, labels per round and selection -- on contexts the student did not
  visit: the teacher's closed-loop roll-outs / fresh motion-planner demonstrations
  (``OPDConfig.collect.context_source``);
* ``opd_action_only`` / ``opd_joint`` (not in :data:`DEFAULT_METHODS`): ``opd_iterative``'s
  run with the action loss only / the joint video + action loss
  (``OPDConfig.loss.action_only``), whichever arm ``opd_iterative`` is not;
* ``distill_then_finetune`` (not in :data:`DEFAULT_METHODS`): OPD for the first half of
  each budget's rounds, then PPO post-training from its selected adapters for the rest;
* ``ppo_student``: PPO post-training of the same released student through the
  same JointLoRA adapters (:func:`~torchrl_wamopd.baselines.train_student_ppo`),
  one run, checkpointed at the same budgets;
* ``ppo_scratch``: PPO from scratch on state observations
  (:func:`~torchrl_wamopd.baselines.train_ppo`), one run, checkpointed at
  log-spaced budgets;

plus the released teacher and student as reference lines.

**Env steps** are ManiSkill control steps: a macro-step of chunk ``H`` counts
``H``. For OPD they include every roll-out the method makes -- collection,
calibration trajectories and the screening roll-outs that select its
checkpoint (reported separately, and all counted on the x-axis); for
off-policy distillation on demonstrations, the planner's and the replay's control
steps. PPO runs train
without intermediate evaluation, so their count is their training frames.

**Evaluation**: every checkpoint is evaluated by
:func:`~torchrl_wamopd.evaluation.paired_evaluate` on the held-out scene seeds
``EVAL_SEED_BASE + first_seed + i`` x the locked noise banks, exactly as
``wamopd eval`` does (:func:`~torchrl_wamopd.workflows.wam_spec`: WAM env of
``max_macro_steps`` macro-steps, ``LockedNoiseBank(task, bank)``). Each point is
its own evaluation call (resumable unit by unit); the WAM points must reproduce
the released student's first observation on every unit (checked). PPO from
scratch is a state policy: it runs on a state env reset on the same scene
seeds with the same control-step horizon (``max_macro_steps x H`` policy
calls); that the two env kinds build the same scene for a seed is checked
on the simulator state (poses and velocities of every actor and articulation).
A deterministic state policy ignores the noise bank, so its banks repeat the
same episode: they are still run, so that every point is scored on the same
units and the McNemar test against the released student stays paired.

Outputs (``out_dir``): ``compare.json`` (config, every point, references,
env steps to reach the teacher; a rerun skips finished points),
``compare.md``, ``compare.png`` (success vs env steps, log x-axis),
``paired_all.json`` (one :class:`~torchrl_wamopd.evaluation.PairedResult` over
all points), ``eval/`` (per-point paired results) and ``runs/`` (training runs).

The package, one concept per module: :mod:`~torchrl_wamopd.compare.config`
(:class:`CompareConfig`, :func:`log_budgets`), :mod:`~torchrl_wamopd.compare.runner`
(:func:`run_comparison` and the record), :mod:`~torchrl_wamopd.compare.points` (the
training runs and their points, one loop for every method),
:mod:`~torchrl_wamopd.compare.summary` (statistics and pairing checks),
:mod:`~torchrl_wamopd.compare.report` (Markdown and plot); its command-line
options are in :mod:`torchrl_wamopd.cli.flags`.

Examples:
    >>> from torchrl_wamopd.compare import CompareConfig, log_budgets
    >>> CompareConfig(ppo_scratch={"total_frames": 20_000}, training={"ppo_points": 3}).scratch_budgets()
    [2000, 8000, 20000]
"""

from torchrl_wamopd.utils.lazy import lazy_exports

# names load on first use: the config imports without torch (the command line reads it)
lazy_exports(
    __name__,
    {
        "torchrl_wamopd.compare.config": (
            "DEFAULT_METHODS",
            "METHODS",
            "OFF_POLICY_METHODS",
            "CompareConfig",
            "CompareTraining",
            "log_budgets",
        ),
        "torchrl_wamopd.compare.report": ("LABELS", "print_summary", "write_compare_report"),
        "torchrl_wamopd.compare.runner": ("SCHEMA", "run_comparison"),
        "torchrl_wamopd.compare.summary": ("scene_pairing_check", "steps_to_reach"),
    },
)

__all__ = [
    "DEFAULT_METHODS",
    "LABELS",
    "METHODS",
    "OFF_POLICY_METHODS",
    "SCHEMA",
    "CompareConfig",
    "CompareTraining",
    "log_budgets",
    "print_summary",
    "run_comparison",
    "scene_pairing_check",
    "steps_to_reach",
    "write_compare_report",
]
