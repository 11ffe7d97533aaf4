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
  and ``opd_action_only`` / ``opd_joint`` (``opd_iterative`` with the action loss only /
  the joint video + action loss);
* :class:`_StudentPPOPoints`: PPO post-training of the released student;
* :class:`_DistillFinetunePoints`: ``distill_then_finetune``, OPD for the first half of a
  budget's rounds then PPO post-training from its selected adapters;
* :class:`_ScratchPPOPoints`: PPO from scratch on state observations.

With several ``train_seeds`` every method runs once per seed (``runs/<method>/seed<s>/``,
points ``method@budget/s<seed>``); with one, the keys and folders carry no seed.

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
import dataclasses
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from torchrl_wamopd.utils.io import atomic_write_json, read_json

if TYPE_CHECKING:
    from torchrl_wamopd.compare.runner import _Comparison

__all__ = ["POINT_LOOPS", "point_key"]


def point_key(method: str, budget: int | None = None, seed: int | None = None) -> str:
    """The record key of a point: ``"method@budget"`` (``"/s<seed>"`` after it for one of
    several training seeds), or ``method`` for a reference.

    Examples:
        >>> point_key("opd_fixed", 1280), point_key("opd_fixed", 1280, seed=2)
        ('opd_fixed@1280', 'opd_fixed@1280/s2')
    """
    key = method if budget is None else f"{method}@{int(budget)}"
    return key if seed is None else f"{key}/s{int(seed)}"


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
        seed: the training seed (``None``: the only one; no seed in keys and folders).
    """

    #: the file a point keeps (copied from the run folder after training)
    artifact = "adapters.safetensors"
    #: evaluate on the state env (PPO from scratch) instead of the WAM env
    state_env = False

    def __init__(self, cmp: _Comparison, method: str, seed: int | None = None):
        self.cmp, self.method, self.seed = cmp, method, seed
        self.config = cmp.config
        self.train_seed = cmp.config.train_seeds[0] if seed is None else int(seed)
        self.run_dir = cmp.out / "runs" / method
        if seed is not None:
            self.run_dir = self.run_dir / f"seed{int(seed)}"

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
            key = point_key(self.method, budget, self.seed)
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
            cmp.add_point(key, self.method, budget, {**rec, "train_seed": self.train_seed}, ev)
            bar.update(1)

    def _adapted_policy(
        self, artifact: Path, *, rank: int, alpha: float | None, noise_scale: float = 1.0
    ):
        from torchrl_wamopd.modules import WAMPolicy

        model = self.cmp.adapted(artifact, rank=rank, alpha=alpha)
        return WAMPolicy(model, noise_scale=noise_scale)


class _OPDPoints(_PointLoop):
    """``opd_fixed`` (one point), or ``opd_iterative`` and the off-policy distillation
    methods (one run, a point per budget; one point when the ``opd`` section is a fixed
    package, :func:`one_package`).

    The run collects at the OPD config's ``act_noise_scale``, the release card's student
    temperature where that is ``None``, and its points are deployed at it.
    """

    def __init__(self, cmp: _Comparison, method: str, seed: int | None = None):
        super().__init__(cmp, method, seed)
        rounds = self.targets(cmp, method)[-1][1]
        opd = opd_method_config(self.config, method, seed=self.train_seed, rounds=rounds)
        self.opd = opd.resolved(cmp.release.noise_scale("student"))

    @classmethod
    def targets(cls, cmp: _Comparison, method: str) -> list[tuple[int, int]]:
        one = one_package(cmp.config, method)
        rounds = [1] if one else cmp.config.wam_rounds(cmp.chunk)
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
            screen=bool(cfg.screening.screening_seeds),
            demo_source=cmp.demo_source() if cfg.collect.context_source == "demos" else None,
        )
        todo = cfg.iterations if cfg.mode == "fixed_package" else target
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
        scale = o.collect.act_noise_scale
        if scale is None:
            scale = self.cmp.release.noise_scale("student")
        return self._adapted_policy(artifact, rank=o.lora.lora_rank, alpha=o.lora.lora_alpha,
                                    noise_scale=scale)  # fmt: skip


def one_package(config, method: str) -> bool:
    """Whether an OPD method of ``config`` (a ``CompareConfig``) trains one package.

    ``opd_fixed`` does, and so do the control arms (off-policy, action-only / joint) of
    a fixed-package ``opd`` section such as the default recipe: they vary the recipe
    under test. ``opd_iterative`` never does.
    """
    return method == "opd_fixed" or (
        method != "opd_iterative" and config.opd.mode == "fixed_package"
    )


def opd_method_config(config, method: str, *, seed: int, rounds: int = 1):
    """The ``OPDConfig`` an OPD method of ``config`` trains (before the card's temperature).

    Examples:
        >>> from torchrl_wamopd.compare import CompareConfig
        >>> c = opd_method_config(CompareConfig(opd_recipe="default"), "off_policy_teacher", seed=1)
        >>> c.mode, c.contexts, c.epochs, c.collect.context_source, c.seed
        ('fixed_package', 960, 10, 'teacher', 1)
        >>> opd_method_config(CompareConfig(), "opd_joint", seed=0, rounds=3).rounds
        3
    """
    from torchrl_wamopd.compare.config import OFF_POLICY_METHODS

    source = OFF_POLICY_METHODS.get(method)  # None: the recipe's (the student)
    arms = {"opd_action_only": True, "opd_joint": False}
    extra = {"action_only": arms[method]} if method in arms else {}
    if one_package(config, method):
        return config.opd_config("fixed_package", context_source=source, seed=seed, **extra)
    return config.opd_config("iterative", rounds=rounds, context_source=source, seed=seed, **extra)


class _StudentPPOPoints(_PointLoop):
    """PPO post-training of the released student: one run, a point per budget."""

    @staticmethod
    def targets(cmp: _Comparison, method: str) -> list[tuple[int, int]]:
        r = cmp.config.round_env_steps(cmp.chunk)
        return [(n * r, n) for n in cmp.config.wam_rounds(cmp.chunk)]

    def _ppo_config(self, rounds: int):
        return self.config.student_ppo_config(rounds * self.config.opd.contexts,
                                              seed=self.train_seed)  # fmt: skip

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
        """The PPO policy's mean (the adapted student) at the release card's student
        temperature, as every student row is deployed."""
        cfg = self._ppo_config(target)
        return self._adapted_policy(artifact, rank=cfg.lora_rank, alpha=cfg.lora_alpha,
                                    noise_scale=self.cmp.release.noise_scale("student"))  # fmt: skip


class _DistillFinetunePoints(_PointLoop):
    """``distill_then_finetune``: OPD for the first half of a budget's rounds (one OPD run,
    ``opd_iterative``'s, in ``opd/``), then PPO post-training of the student from that
    point's selected adapters for the rest of the budget (one PPO run per budget, in
    ``ppo@<budget>/``). A point's env steps are OPD's (training and selection) and PPO's;
    a one-round budget is OPD alone."""

    @staticmethod
    def split(rounds: int) -> tuple[int, int]:
        """``(OPD rounds, PPO rounds)`` of a budget of ``rounds`` OPD rounds.

        Examples:
            >>> _DistillFinetunePoints.split(1), _DistillFinetunePoints.split(5)
            ((1, 0), (2, 3))
        """
        k = max(1, int(rounds) // 2)
        return k, int(rounds) - k

    targets = staticmethod(_StudentPPOPoints.targets)

    def __init__(self, cmp: _Comparison, method: str, seed: int | None = None):
        super().__init__(cmp, method, seed)
        rounds = max(self.split(r)[0] for _, r in self.targets(cmp, method))
        self.distill = _OPDPoints(cmp, "opd_iterative", seed)
        self.distill.method, self.distill.run_dir = method, self.run_dir / "opd"
        self.distill.opd = dataclasses.replace(self.distill.opd, rounds=rounds)

    def train(self, key: str, target: int) -> tuple[dict[str, Any], Path]:
        import torch

        from torchrl_wamopd.baselines import train_student_ppo

        k, rest = self.split(target)
        rec, adapters = self.distill.train(key, k)
        rec = {**rec, "opd_rounds": k, "env_steps_ppo": 0}
        if rest == 0:
            return rec, adapters
        cmp, opd = self.cmp, self.distill.opd
        ppo_dir = self.run_dir / f"ppo@{target * self.config.round_env_steps(cmp.chunk)}"
        ppo_dir.mkdir(parents=True, exist_ok=True)
        start = ppo_dir / "init_adapters.safetensors"
        if not start.is_file():  # the OPD point's selection, kept for the resumed run
            shutil.copyfile(adapters, start)
        cfg = self.config.student_ppo_config(
            rest * self.config.opd.contexts, seed=self.train_seed, init_adapters=str(start),
            lora_rank=opd.lora.lora_rank, lora_alpha=opd.lora.lora_alpha,
        )  # fmt: skip
        resume = (ppo_dir / "checkpoint.pt").is_file()
        if resume:
            frames = int(torch.load(ppo_dir / "checkpoint.pt", weights_only=True)["frames"])
            if frames > cfg.total_frames:
                raise ValueError(f"{ppo_dir} is already past point {key}; delete the folder")
        summary = train_student_ppo(cfg, student=cmp.student, codec=cmp.codec, out_dir=ppo_dir,
                                    resume=resume, progress=cmp.progress,
                                    budget_unit="macro_steps")  # fmt: skip
        steps = int(summary["frames"]) * cmp.chunk
        rec["env_steps_ppo"] = steps
        rec["env_steps_train"] += steps
        rec["env_steps"] += steps
        rec["iterations"] = int(summary["iterations"])
        return rec, ppo_dir / "lora_adapters.safetensors"

    def policy(self, artifact: Path, target: int):
        """The PPO-finetuned adapters at the release card's student temperature."""
        o = self.distill.opd
        return self._adapted_policy(artifact, rank=o.lora.lora_rank, alpha=o.lora.lora_alpha,
                                    noise_scale=self.cmp.release.noise_scale("student"))  # fmt: skip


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
            self.config.scratch_ppo_config(target, seed=self.train_seed),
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
    "opd_action_only": _OPDPoints,
    "opd_joint": _OPDPoints,
    "off_policy_teacher": _OPDPoints,
    "off_policy_demos": _OPDPoints,
    "distill_then_finetune": _DistillFinetunePoints,
    "ppo_student": _StudentPPOPoints,
    "ppo_scratch": _ScratchPPOPoints,
}
