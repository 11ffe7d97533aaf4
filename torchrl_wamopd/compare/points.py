"""The training runs of a comparison, each checkpointed at its budgets (one point per budget).

Every method runs one loop, :meth:`_PointLoop.run`: for each budget not yet in the
record, train the method's run (resumed from its folder ``runs/<method>/``) up to
that budget, keep the point's artefact and ``meta.json`` (env steps, wall time)
in ``runs/<method>/points/<budget>/``, then evaluate the artefact and add the
point. What differs between methods -- the budgets, how to train up to one and how
to turn the artefact into a policy -- is the subclasses' part:

* :class:`_OPDPoints`: ``opd_fixed`` (one package) and ``opd_iterative`` (one
  run, its screening-selected adapters after every budget's rounds), and the
  off-policy distillation runs ``off_policy_teacher`` / ``off_policy_demos``
  (``opd_iterative`` with contexts from the teacher's roll-outs / demonstrations);
* :class:`_StudentPPOPoints`: PPO post-training of the released student;
* :class:`_ScratchPPOPoints`: PPO from scratch on state observations.

A point whose ``meta.json`` exists is not trained again (a crash between training
and evaluation resumes at the evaluation); a run folder already past a missing
point is refused.

Examples:
    >>> from torchrl_wamopd.compare.points import point_key
    >>> point_key("ppo_scratch", 2000), point_key("teacher")
    ('ppo_scratch@2000', 'teacher')
"""

from __future__ import annotations

import abc
import copy
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from torchrl_wamopd.utils.io import atomic_write_json, read_json

if TYPE_CHECKING:
    from torchrl_wamopd.compare.runner import _Comparison

__all__ = ["POINT_LOOPS", "point_key"]


def point_key(method: str, budget: int | None = None) -> str:
    """The record key of a point: ``"method@budget"``, or ``method`` for a reference.

    Examples:
        >>> point_key("opd_fixed", 1280)
        'opd_fixed@1280'
    """
    return method if budget is None else f"{method}@{int(budget)}"


def _previous_wall(run_dir: Path, budget: int) -> float:
    """Training wall time of the run's largest finished point below ``budget``."""
    best, wall = -1, 0.0
    for meta in (run_dir / "points").glob("*/meta.json"):
        b = int(meta.parent.name)
        if best < b < budget:
            best, wall = b, float(read_json(meta, what="point meta").get("train_wall_s", 0.0))
    return wall


class _PointLoop(abc.ABC):
    """One method's run and its points; subclasses say how to train and load a point.

    Args:
        cmp: the comparison (config, release, record, output folder).
        method: one of :data:`~torchrl_wamopd.compare.METHODS`.
    """

    #: the file a point keeps (copied from the run folder after training)
    artifact = "adapters.safetensors"
    #: evaluate on the state env (PPO from scratch) instead of the WAM env
    state_env = False

    def __init__(self, cmp: _Comparison, method: str):
        self.cmp, self.method = cmp, method
        self.config = cmp.config
        self.run_dir = cmp.out / "runs" / method

    @staticmethod
    @abc.abstractmethod
    def targets(cmp: _Comparison, method: str) -> list[tuple[int, int]]:
        """``(budget in env steps, training target)`` of every point, increasing."""

    @abc.abstractmethod
    def train(self, key: str, target: int) -> tuple[dict[str, Any], Path]:
        """Train the run up to ``target``; the point's record (no wall time) and artefact."""

    @abc.abstractmethod
    def policy(self, artifact: Path, target: int):
        """The policy a point's artefact holds."""

    def run(self, bar) -> None:
        """Train, keep, evaluate and record every point not yet in the record."""
        cmp = self.cmp
        for budget, target in self.targets(cmp, self.method):
            key = point_key(self.method, budget)
            if cmp.done(key):
                bar.update(1)
                continue
            point_dir = self.run_dir / "points" / f"{budget}"
            meta_path = point_dir / "meta.json"
            if not meta_path.is_file():
                t0 = time.time()
                rec, source = self.train(key, target)
                wall = _previous_wall(self.run_dir, budget) + time.time() - t0
                rec["train_wall_s"] = round(wall, 2)
                point_dir.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(source, point_dir / self.artifact)
                atomic_write_json(meta_path, rec, indent=1, default=str)
            rec = read_json(meta_path, what="point meta")
            policy = self.policy(point_dir / self.artifact, target)
            ev = cmp.evaluate(key, policy, state_env=self.state_env)
            cmp.add_point(key, self.method, budget, rec, ev)
            bar.update(1)

    def _adapted_policy(
        self, artifact: Path, *, rank: int, alpha: float | None, noise_scale: float = 1.0
    ):
        from torchrl_wamopd.modules import WAMPolicy

        model = self.cmp.adapted(artifact, rank=rank, alpha=alpha)
        return WAMPolicy(model, noise_scale=noise_scale)


class _OPDPoints(_PointLoop):
    """``opd_fixed`` (one point), or ``opd_iterative`` and the off-policy distillation
    methods (one run, a point per budget).

    The run collects at the OPD config's ``act_noise_scale``, the release card's student
    temperature where that is ``None``, and its points are deployed at it.
    """

    def __init__(self, cmp: _Comparison, method: str):
        from torchrl_wamopd.compare.config import OFF_POLICY_METHODS

        super().__init__(cmp, method)
        student_scale = cmp.release.noise_scale("student")
        if method == "opd_fixed":
            opd = self.config.opd_config("fixed_package")
        else:
            rounds = self.targets(cmp, method)[-1][1]
            source = OFF_POLICY_METHODS.get(method)  # None: the recipe's (the student)
            opd = self.config.opd_config("iterative", rounds=rounds, context_source=source)
        self.opd = opd.resolved(student_scale)

    @staticmethod
    def targets(cmp: _Comparison, method: str) -> list[tuple[int, int]]:
        rounds = [1] if method == "opd_fixed" else cmp.config.wam_rounds(cmp.chunk)
        return [(r * cmp.config.round_env_steps(cmp.chunk), r) for r in rounds]

    def train(self, key: str, target: int) -> tuple[dict[str, Any], Path]:
        from torchrl_wamopd.trainers import OPDTrainer

        cmp, cfg, run_dir = self.cmp, self.opd, self.run_dir
        trainer = OPDTrainer(
            copy.deepcopy(cmp.student),
            cmp.teacher,
            cmp.wam_env_fn(cfg.macro_steps_per_trajectory),
            config=cfg,
            out_dir=run_dir,
            resume=True,
            progress=cmp.progress,
            screen=self.config.opd_screen,
            demo_source=cmp.demo_source() if cfg.context_source == "demos" else None,
        )
        todo = cfg.iterations if self.method == "opd_fixed" else target
        if trainer.iteration > todo:
            raise ValueError(
                f"{run_dir} is already past {todo} iterations but point {key} is missing; "
                "delete the run folder"
            )
        trainer.train(max_iterations=todo - trainer.iteration)
        selection = read_json(run_dir / "selected" / "selection.json", what="OPD selection")
        entry = trainer.history[-1]
        train_steps = int(entry["env_steps"])
        screen_steps = int(entry.get("screen_env_steps", 0))
        rec = {
            "env_steps_train": train_steps,
            "env_steps_selection": screen_steps,
            "env_steps": train_steps + screen_steps,
            "optim_steps": int(entry["optim_steps"]),
            "selected_iteration": int(selection["selected"]["iteration"]),
        }
        return rec, run_dir / "selected" / "adapters.safetensors"

    def policy(self, artifact: Path, target: int):
        """The adapted student at the temperature it collected at (``act_noise_scale``;
        ``None``: the release card's student temperature)."""
        o = self.opd
        scale = o.act_noise_scale
        if scale is None:
            scale = self.cmp.release.noise_scale("student")
        return self._adapted_policy(artifact, rank=o.lora_rank, alpha=o.lora_alpha,
                                    noise_scale=scale)  # fmt: skip


class _StudentPPOPoints(_PointLoop):
    """PPO post-training of the released student: one run, a point per budget."""

    @staticmethod
    def targets(cmp: _Comparison, method: str) -> list[tuple[int, int]]:
        r = cmp.config.round_env_steps(cmp.chunk)
        return [(n * r, n) for n in cmp.config.wam_rounds(cmp.chunk)]

    def _ppo_config(self, rounds: int):
        return self.config.student_ppo_config(rounds * self.config.opd_contexts)

    def train(self, key: str, target: int) -> tuple[dict[str, Any], Path]:
        import torch

        from torchrl_wamopd.baselines import train_student_ppo

        cmp, run_dir, cfg = self.cmp, self.run_dir, self._ppo_config(target)
        resume = (run_dir / "checkpoint.pt").is_file()
        if resume:
            frames = int(torch.load(run_dir / "checkpoint.pt", weights_only=True)["frames"])
            if frames > cfg.total_frames:
                raise ValueError(
                    f"{run_dir} is already at {frames} macro-steps, past point {key}; "
                    "delete the run folder"
                )
        summary = train_student_ppo(
            cfg,
            student=cmp.student,
            codec=cmp.codec,
            out_dir=run_dir,
            resume=resume,
            progress=cmp.progress,
            budget_unit="macro_steps",  # the config's budgets: one OPD round of contexts
        )
        steps = int(summary["frames"]) * cmp.chunk  # macro-steps -> control steps
        rec = {
            "env_steps_train": steps,
            "env_steps_selection": 0,
            "env_steps": steps,
            "iterations": int(summary["iterations"]),
        }
        return rec, run_dir / "lora_adapters.safetensors"

    def policy(self, artifact: Path, target: int):
        # the deterministic PPO policy is the Gaussian's mean: the adapted student's chunk
        cfg = self._ppo_config(target)
        return self._adapted_policy(artifact, rank=cfg.lora_rank, alpha=cfg.lora_alpha)


class _ScratchPPOPoints(_PointLoop):
    """PPO from scratch on state observations: one run, a point per budget."""

    artifact = "checkpoint.pt"
    state_env = True

    @staticmethod
    def targets(cmp: _Comparison, method: str) -> list[tuple[int, int]]:
        return [(b, b) for b in cmp.config.scratch_budgets()]

    def train(self, key: str, target: int) -> tuple[dict[str, Any], Path]:
        from torchrl_wamopd.baselines import load_ppo_checkpoint, train_ppo

        run_dir = self.run_dir
        resume = (run_dir / "checkpoint.pt").is_file()
        if resume and int(load_ppo_checkpoint(run_dir)["frames"]) > target:
            raise ValueError(f"{run_dir} is already past point {key}; delete the run folder")
        summary = train_ppo(
            self.config.scratch_ppo_config(target),
            out_dir=run_dir,
            resume=resume,
            progress=self.cmp.progress,
        )
        rec = {
            "env_steps_train": int(summary["frames"]),
            "env_steps_selection": 0,
            "env_steps": int(summary["frames"]),
            "iterations": int(summary["iterations"]),
        }
        return rec, run_dir / "checkpoint.pt"

    def policy(self, artifact: Path, target: int):
        from torchrl_wamopd.baselines import load_ppo_actor

        env = self.cmp.state_env_fn()()
        try:
            return load_ppo_actor(artifact, env=env)
        finally:
            env.close()


#: The point loop of every method.
POINT_LOOPS: dict[str, type[_PointLoop]] = {
    "opd_fixed": _OPDPoints,
    "opd_iterative": _OPDPoints,
    "off_policy_teacher": _OPDPoints,
    "off_policy_demos": _OPDPoints,
    "ppo_student": _StudentPPOPoints,
    "ppo_scratch": _ScratchPPOPoints,
}
