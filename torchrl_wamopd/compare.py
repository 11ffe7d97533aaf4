"""OPD against PPO at matched env-step budgets, evaluated exactly paired (issue #9).

Methods, all starting from the task's release (``torchrl_wamopd/released/<task>``):

* ``opd_fixed``: the paper's recipe, one fixed package (8 student trajectories,
  160 labelled contexts, 3 epochs = 120 optimiser steps, screening selection);
* ``opd_iterative``: rounds of fresh collection + labelling + 1 epoch, DAgger
  beta mixing, aggregated; one run, its screening-selected checkpoint after
  every budget's number of rounds;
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
checkpoint (reported separately, and all counted on the x-axis). PPO runs train
without intermediate evaluation, so their count is their training frames.

**Evaluation**: every checkpoint is evaluated by
:func:`~torchrl_wamopd.evaluation.paired_evaluate` on the held-out scene seeds
``EVAL_SEED_BASE + first_seed + i`` x the locked noise banks, exactly as
:func:`~torchrl_wamopd.workflows.evaluate_models` does (WAM env of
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
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import math
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch

from torchrl_wamopd.trainers.config import JsonConfig
from torchrl_wamopd.utils.io import atomic_write_text

__all__ = [
    "METHODS",
    "CompareConfig",
    "add_compare_arguments",
    "compare_config_from_args",
    "log_budgets",
    "print_summary",
    "run_comparison",
    "scene_pairing_check",
    "steps_to_reach",
    "write_compare_report",
]

METHODS = ("opd_fixed", "opd_iterative", "ppo_student", "ppo_scratch")
LABELS = {
    "teacher": "teacher (released)",
    "released": "student (released)",
    "opd_fixed": "OPD, fixed package",
    "opd_iterative": "OPD, iterative",
    "ppo_student": "PPO post-training of the student",
    "ppo_scratch": "PPO from scratch (state obs)",
}
SCHEMA = "torchrl_wamopd.compare/v1"
# Config fields that may differ on a rerun of the same output folder.
_FREE = ("methods", "num_threads")


def log_budgets(max_frames: int, points: int, *, step: int) -> list[int]:
    """``points`` log-spaced budgets up to ``max_frames``, rounded up to multiples of ``step``.

    Args:
        max_frames: the largest budget (rounded up to a multiple of ``step``).
        points: how many budgets (duplicates after rounding are dropped).

    Keyword Args:
        step: the granularity (a PPO batch).

    Returns:
        Increasing budgets, the first ``step``, the last ``>= max_frames``.

    Examples:
        >>> log_budgets(100_000, 5, step=2000)
        [2000, 6000, 16000, 38000, 100000]
        >>> log_budgets(400, 3, step=200)
        [200, 400]
    """
    if max_frames < 1 or points < 1 or step < 1:
        raise ValueError(f"need max_frames, points, step >= 1, got {max_frames}, {points}, {step}")
    top = math.ceil(max_frames / step)
    if points == 1 or top == 1:
        return [top * step]
    out = []
    for i in range(points):
        x = top ** (i / (points - 1))
        out.append(max(1, math.ceil(round(x, 9))) * step)
    return sorted(set(out))


@dataclass
class CompareConfig(JsonConfig):
    """What a comparison run does; a rerun into the same folder must match it.

    Attributes:
        task: ManiSkill task with a release (``load_released(task)``).
        release: a release folder instead of the task's packaged one.
        num_seeds, first_seed: held-out scene seeds
            ``EVAL_SEED_BASE + first_seed + i``, ``i < num_seeds``.
        banks: locked noise banks (units = seeds x banks).
        max_macro_steps: evaluation episode length in macro-steps (PPO from
            scratch gets the same number of control steps); ``None``: the
            release's horizon (:func:`~torchrl_wamopd.workflows.release_horizon`).
        methods: which of :data:`METHODS` to run.
        wam_budgets: training env-step budgets of ``opd_iterative`` and
            ``ppo_student``, each rounded up to whole OPD rounds
            (``opd_contexts x H`` env steps).
        opd_trajectories, opd_contexts, opd_epochs, opd_batch_size, opd_lr: the OPD
            recipe (paper: 8, 160, 3, 4, 2e-5); contexts / trajectories is the
            collection episode length in macro-steps. ``opd_trajectories=None``:
            ``opd_contexts // max_macro_steps`` (8 at the usual horizon of 20), as
            :func:`~torchrl_wamopd.workflows.quickstart` does.
        opd_screen: select OPD checkpoints on the screening seeds (paper recipe);
            the screening roll-outs count as env steps.
        opd_calibration_trajectories: OPD calibration trajectories (selection tie-break).
        iterative_epochs, iterative_beta_schedule, iterative_beta0, iterative_beta_decay:
            per-round epochs and DAgger mixing of ``opd_iterative``.
        ppo_student_reward: ``"dense"`` or ``"sparse"`` reward of ``ppo_student``.
        ppo_student_lr: its adapter / log-std learning rate.
        ppo_budgets: env-step budgets of ``ppo_scratch``; empty: ``ppo_points``
            log-spaced up to ``ppo_frames`` (:func:`log_budgets`).
        ppo_frames, ppo_points: see ``ppo_budgets``.
        ppo_frames_per_batch, ppo_num_minibatches: PPO-from-scratch batch
            (budgets are rounded up to whole batches).
        seed: seeds every training run.
        num_threads: torch intra-op threads during the run (``None``: leave).

    Examples:
        >>> cfg = CompareConfig(wam_budgets=(1000, 4000), ppo_frames=20_000, ppo_points=3)
        >>> cfg.wam_rounds(chunk=8), cfg.scratch_budgets()
        ([1, 4], [2000, 8000, 20000])
        >>> CompareConfig.from_dict(cfg.to_dict()) == cfg
        True
    """

    task: str = "PushCube-v1"
    release: str | None = None
    num_seeds: int = 10
    first_seed: int = 0
    banks: tuple[int, ...] = (0, 1)
    max_macro_steps: int | None = None
    methods: tuple[str, ...] = METHODS
    wam_budgets: tuple[int, ...] = (1280, 3840, 12800)
    opd_trajectories: int | None = None
    opd_contexts: int = 160
    opd_epochs: int = 3
    opd_batch_size: int = 4
    opd_lr: float = 2e-5
    opd_screen: bool = True
    opd_calibration_trajectories: int = 2
    iterative_epochs: int = 1
    iterative_beta_schedule: str = "exponential"
    iterative_beta0: float = 0.5
    iterative_beta_decay: float = 0.5
    ppo_student_reward: str = "dense"
    ppo_student_lr: float = 1e-4
    ppo_budgets: tuple[int, ...] = ()
    ppo_frames: int = 100_000
    ppo_points: int = 5
    ppo_frames_per_batch: int = 2000
    ppo_num_minibatches: int = 32
    seed: int = 0
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        self.banks = tuple(int(b) for b in self.banks)
        self.methods = tuple(str(m) for m in self.methods)
        self.wam_budgets = tuple(int(b) for b in self.wam_budgets)
        self.ppo_budgets = tuple(int(b) for b in self.ppo_budgets)
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"unknown methods {unknown}; known: {list(METHODS)}")
        if self.num_seeds < 1 or not self.banks:
            raise ValueError("need num_seeds >= 1 and at least one bank")
        if self.max_macro_steps is not None and self.max_macro_steps < 1:
            raise ValueError(f"max_macro_steps must be >= 1, got {self.max_macro_steps}")
        if any(b < 1 for b in self.wam_budgets + self.ppo_budgets):
            raise ValueError("budgets must be >= 1 env step")
        if self.ppo_student_reward not in ("dense", "sparse"):
            raise ValueError(
                f"ppo_student_reward must be 'dense' or 'sparse', got {self.ppo_student_reward!r}"
            )
        if self.iterative_beta_schedule == "linear":
            # a prefix of a linear schedule depends on the total number of rounds
            raise ValueError(
                "iterative_beta_schedule='linear' depends on the total rounds, so the "
                "checkpoints of one run would not be the shorter runs; use 'exponential', "
                "'constant' or 'none'"
            )

    def resolved(self, card: dict) -> CompareConfig:
        """A copy with ``max_macro_steps`` / ``opd_trajectories`` filled in from a release card.

        Examples:
            >>> c = CompareConfig().resolved({"release_config": {"max_macro_steps": 32}})
            >>> c.max_macro_steps, c.opd_trajectories
            (32, 5)
        """
        from torchrl_wamopd.workflows import release_horizon

        horizon = self.max_macro_steps or release_horizon(card)
        traj = self.opd_trajectories or max(1, self.opd_contexts // horizon)
        return replace(self, max_macro_steps=int(horizon), opd_trajectories=int(traj))

    @property
    def eval_seeds(self) -> list[int]:
        """The held-out scene seeds."""
        from torchrl_wamopd.workflows import EVAL_SEED_BASE

        base = EVAL_SEED_BASE + self.first_seed
        return list(range(base, base + self.num_seeds))

    def round_env_steps(self, chunk: int) -> int:
        """Env steps of one OPD package / round: ``opd_contexts x chunk``."""
        return self.opd_contexts * int(chunk)

    def wam_rounds(self, chunk: int) -> list[int]:
        """The budgets of ``opd_iterative`` / ``ppo_student`` in whole OPD rounds."""
        r = self.round_env_steps(chunk)
        return sorted({max(1, math.ceil(b / r)) for b in self.wam_budgets})

    def scratch_budgets(self) -> list[int]:
        """The budgets of ``ppo_scratch`` (whole PPO batches)."""
        step = self.ppo_frames_per_batch
        if self.ppo_budgets:
            return sorted({math.ceil(b / step) * step for b in self.ppo_budgets})
        return log_budgets(self.ppo_frames, self.ppo_points, step=step)

    def opd_config(self, mode: str, rounds: int = 1):
        """The :class:`~torchrl_wamopd.trainers.OPDConfig` of an OPD method."""
        from torchrl_wamopd.trainers import OPDConfig

        common = dict(
            task=self.task,
            num_trajectories=self.opd_trajectories,
            contexts=self.opd_contexts,
            batch_size=self.opd_batch_size,
            lr=self.opd_lr,
            calibration_trajectories=self.opd_calibration_trajectories,
            seed=self.seed,
        )
        if not self.opd_screen:
            common["screening_seeds"] = ()
        if mode == "fixed_package":
            return OPDConfig(mode="fixed_package", epochs=self.opd_epochs, **common)
        return OPDConfig(
            mode="iterative",
            rounds=int(rounds),
            epochs=self.iterative_epochs,
            beta_schedule=self.iterative_beta_schedule,
            beta0=self.iterative_beta0,
            beta_decay=self.iterative_beta_decay,
            **common,
        )

    def student_ppo_config(self, macro_frames: int):
        """The :class:`~torchrl_wamopd.baselines.StudentPPOConfig` of ``ppo_student``."""
        from torchrl_wamopd.baselines import StudentPPOConfig

        return StudentPPOConfig(
            task=self.task,
            reward=self.ppo_student_reward,
            max_macro_steps=self.max_macro_steps,
            total_frames=int(macro_frames),
            frames_per_batch=self.opd_contexts,  # one PPO batch = one OPD round of data
            num_minibatches=max(1, self.opd_contexts // 40),
            lr=self.ppo_student_lr,
            seed=self.seed,
            eval_every=0,
            eval_at_start=False,
            eval_episodes=0,
            checkpoint_every=1,
            num_threads=self.num_threads,
        )

    def scratch_ppo_config(self, frames: int):
        """The :class:`~torchrl_wamopd.baselines.PPOConfig` of ``ppo_scratch``."""
        from torchrl_wamopd.baselines import PPOConfig

        return PPOConfig(
            task=self.task,
            total_frames=int(frames),
            frames_per_batch=self.ppo_frames_per_batch,
            num_minibatches=min(self.ppo_num_minibatches, self.ppo_frames_per_batch),
            num_workers=1,
            seed=self.seed,
            eval_every=0,
            eval_episodes=0,
            checkpoint_every=10**9,
            num_threads=self.num_threads,
        )


# ----------------------------------------------------------------------------- helpers


def _atomic_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=1, allow_nan=False, default=str))


@contextlib.contextmanager
def _threads(n: int | None):
    previous = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@contextlib.contextmanager
def _renderer_kept_alive(task: str):
    """Hold one small rgb env open for the block.

    SAPIEN drops its render device once no rendering env is alive (closing one
    and garbage collection do it), and the next rgb env then pays the whole
    start-up again: about 15 s per env on a CPU (lavapipe) instead of 0.5 s. A
    comparison builds dozens of short-lived envs (collectors, screening, every
    evaluation), so one env held open saves minutes. It is never stepped.
    """
    from torchrl_wamopd.envs import ManiSkillEnv

    env = ManiSkillEnv(task, obs_mode="rgb", image_size=64)
    try:
        yield env
    finally:
        env.close()


def _key(method: str, budget: int | None = None) -> str:
    return method if budget is None else f"{method}@{int(budget)}"


def steps_to_reach(points: Sequence[dict[str, Any]], target: float) -> dict[str, Any]:
    """The first (fewest env steps) point whose success rate is at or above ``target``.

    Args:
        points: dicts with ``"env_steps"`` and ``"success_rate"``.
        target: the success rate to reach (the released teacher's).

    Returns:
        ``{"reached": bool, "env_steps": int | None, "max_env_steps": int}``.

    Examples:
        >>> pts = [{"env_steps": 10, "success_rate": 0.1}, {"env_steps": 30, "success_rate": 0.3}]
        >>> steps_to_reach(pts, 0.25)
        {'reached': True, 'env_steps': 30, 'max_env_steps': 30}
        >>> steps_to_reach(pts, 0.5)["reached"]
        False
    """
    ordered = sorted(points, key=lambda p: p["env_steps"])
    top = int(ordered[-1]["env_steps"]) if ordered else 0
    for p in ordered:
        if p["success_rate"] >= target - 1e-12:
            return {"reached": True, "env_steps": int(p["env_steps"]), "max_env_steps": top}
    return {"reached": False, "env_steps": None, "max_env_steps": top}


def _ratio_text(opd: dict[str, Any], ppo: dict[str, Any]) -> tuple[float | None, str]:
    """OPD / PPO-from-scratch env steps to the teacher: a value, or a bound, in words."""
    if opd["reached"] and ppo["reached"]:
        r = opd["env_steps"] / max(ppo["env_steps"], 1)
        return r, f"{r:.3g}"
    if opd["reached"] and not ppo["reached"]:
        bound = opd["env_steps"] / max(ppo["max_env_steps"], 1)
        return (
            None,
            f"< {bound:.3g} (PPO from scratch did not reach it within {ppo['max_env_steps']})",
        )
    if not opd["reached"] and ppo["reached"]:
        bound = opd["max_env_steps"] / max(ppo["env_steps"], 1)
        return None, f"> {bound:.3g} (OPD did not reach it within {opd['max_env_steps']})"
    return None, "undefined (neither reached it)"


def scene_pairing_check(wam_env, state_env, seeds: Sequence[int]) -> dict[str, Any]:
    """Reset two env kinds on the same scene seeds and compare their simulator states.

    The state compared is ManiSkill's ``get_state_dict()`` without the controller
    (poses and velocities of every actor and articulation), which does not depend
    on the observation or control mode.

    Args:
        wam_env: an env whose reset takes ``seed=`` (e.g. :func:`make_wam_env`).
        state_env: another (e.g. a state-observation ``ManiSkillEnv``).
        seeds: scene seeds.

    Returns:
        ``{"seeds": n, "max_abs_diff": float, "equal": bool}`` (equal: every
        difference below 1e-5).
    """
    from mani_skill.utils import common

    def state(env, seed):
        env.reset(seed=int(seed))
        base = env
        while not hasattr(base, "unwrapped") or not hasattr(base.unwrapped, "get_state_dict"):
            base = base.base_env
        sd = dict(base.unwrapped.get_state_dict())
        sd.pop("controller", None)
        return common.flatten_state_dict(sd, use_torch=True).float().reshape(-1).cpu()

    worst = 0.0
    for s in seeds:
        a, b = state(wam_env, s), state(state_env, s)
        if a.shape != b.shape:
            return {"seeds": len(seeds), "max_abs_diff": math.inf, "equal": False}
        worst = max(worst, float((a - b).abs().max()) if a.numel() else 0.0)
    return {"seeds": len(seeds), "max_abs_diff": worst, "equal": worst < 1e-5}


# ----------------------------------------------------------------------------- runner


class _Comparison:
    """Holds the run's state: release, JSON record, output folders."""

    def __init__(self, config: CompareConfig, out_dir: str | Path, progress: bool):
        from torchrl_wamopd.trainers import load_released

        self.given = config
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        if config.release is None:
            loaded = load_released(config.task)
        else:
            loaded = load_released(path=config.release)
        self.student, self.teacher, self.codec, self.card = loaded
        self.config = config.resolved(self.card)  # horizon and trajectories from the release
        self.chunk = int(self.student.config.chunk)
        self.json_path = self.out / "compare.json"
        self.record = self._load_record()
        self.record["chunk"] = self.chunk

    def expected_keys(self) -> list[str]:
        """Every point of the configured run, references first."""
        c, r = self.config, self.config.round_env_steps(self.chunk)
        keys = ["released", "teacher"]
        for m in c.methods:
            if m == "opd_fixed":
                keys.append(_key(m, r))
            elif m in ("opd_iterative", "ppo_student"):
                keys += [_key(m, n * r) for n in c.wam_rounds(self.chunk)]
            else:
                keys += [_key(m, b) for b in c.scratch_budgets()]
        return keys

    # --- record
    def _load_record(self) -> dict[str, Any]:
        cfg = self.given.to_dict()
        if self.json_path.is_file():
            rec = json.loads(self.json_path.read_text())
            if rec.get("schema") != SCHEMA:
                raise ValueError(f"{self.json_path}: expected schema {SCHEMA!r}")
            old = rec.get("config", {})
            diff = sorted(
                k for k in cfg if k not in _FREE and json.dumps(old.get(k)) != json.dumps(cfg[k])
            )
            if diff:
                detail = "; ".join(f"{k}: file {old.get(k)!r}, now {cfg[k]!r}" for k in diff)
                raise ValueError(
                    f"{self.json_path} was made with another config ({detail}); use another "
                    "--out or delete the folder"
                )
            rec["config"] = cfg
            rec["resolved_config"] = self.config.to_dict()
            return rec
        return {
            "schema": SCHEMA,
            "config": cfg,
            "resolved_config": self.config.to_dict(),
            "release": {
                "task": self.config.task,
                "path": self.config.release,
                "screening": self.card.get("screening"),
            },  # fmt: skip
            "points": {},
            "references": {},
        }

    def save(self) -> None:
        _atomic_json(self.json_path, self.record)

    def done(self, key: str) -> bool:
        return key in self.record["points"] or key in self.record["references"]

    # --- evaluation
    def _wam_env_fn(self) -> Callable[[], Any]:
        from torchrl_wamopd.transforms import make_wam_env

        c, codec, mcfg = self.config, self.codec, self.student.config
        return lambda: make_wam_env(
            c.task, codec=codec, config=mcfg, max_macro_steps=c.max_macro_steps
        )

    def _state_env_fn(self) -> Callable[[], Any]:
        from torchrl_wamopd.baselines.ppo import REWARD_MODES
        from torchrl_wamopd.envs import ManiSkillEnv

        c = self.config
        ppo = c.scratch_ppo_config(c.ppo_frames_per_batch)
        horizon = c.max_macro_steps * self.chunk
        return lambda: ManiSkillEnv(
            c.task,
            obs_mode="state",
            control_mode=ppo.control_mode,
            max_episode_steps=horizon,
            reward_mode=REWARD_MODES[ppo.reward],
        )

    def evaluate(self, key: str, policy, *, state_env: bool = False) -> dict[str, Any]:
        """Paired evaluation of one point (resumable per unit); a summary with per-unit outcomes."""
        from torchrl_wamopd.evaluation import paired_evaluate

        c = self.config
        t0 = time.time()
        limit = c.max_macro_steps * (self.chunk if state_env else 1)
        with torch.no_grad():
            result = paired_evaluate(
                {key: policy},
                self._state_env_fn() if state_env else self._wam_env_fn(),
                seeds=c.eval_seeds,
                noise_banks=list(c.banks),
                max_macro_steps=limit,
                task=c.task,
                out_path=self.out / "eval" / f"{key}.json",
                progress_bar=self.progress,
            )
        units = [
            {
                "seed": u["seed"],
                "bank": u["bank"],
                **{
                    f: u["outcomes"][key].get(f)
                    for f in ("success", "progress", "macro_steps", "first_obs_sha256")
                },
            }
            for u in result.units
        ]
        k = sum(bool(u["success"]) for u in units)
        return {
            "env": "state" if state_env else "wam",
            "policy_calls_per_episode": limit,
            "successes": k,
            "n_units": len(units),
            "success_rate": k / len(units),
            "eval_wall_s": round(time.time() - t0, 2),
            "units": units,
        }

    def adapted(self, adapters: Path, *, rank: int, alpha: float | None):
        from torchrl_wamopd.modules import apply_joint_lora, load_lora_adapters

        model = copy.deepcopy(self.student)
        apply_joint_lora(model, rank=rank, alpha=alpha)
        return load_lora_adapters(model, adapters)

    def add_point(self, key: str, method: str, budget: int, train: dict, ev: dict) -> None:
        self.record["points"][key] = {"method": method, "budget": int(budget), **train, **ev}
        self.save()


def _opd_env_fn(cmp: _Comparison, macro_steps: int):
    from torchrl_wamopd.transforms import make_wam_env

    c, codec, mcfg = cmp.config, cmp.codec, cmp.student.config
    return lambda: make_wam_env(c.task, codec=codec, config=mcfg, max_macro_steps=macro_steps)


def _opd_train_record(entry: dict[str, Any], selected: dict[str, Any], wall: float) -> dict:
    train_steps = int(entry["env_steps"])
    screen_steps = int(entry.get("screen_env_steps", 0))
    return {
        "env_steps_train": train_steps,
        "env_steps_selection": screen_steps,
        "env_steps": train_steps + screen_steps,
        "optim_steps": int(entry["optim_steps"]),
        "selected_iteration": int(selected["iteration"]),
        "train_wall_s": round(wall, 2),
    }


def _run_opd(cmp: _Comparison, method: str, bar) -> None:
    """``opd_fixed`` (one point) or ``opd_iterative`` (one run, a point per budget)."""
    from torchrl_wamopd.trainers import OPDTrainer

    c = cmp.config
    if method == "opd_fixed":
        targets = [1]
        cfg = c.opd_config("fixed_package")
    else:
        targets = c.wam_rounds(cmp.chunk)
        cfg = c.opd_config("iterative", rounds=targets[-1])
    run_dir = cmp.out / "runs" / method
    for r in targets:
        budget = r * c.round_env_steps(cmp.chunk)
        key = _key(method, budget)
        if cmp.done(key):
            bar.update(1)
            continue
        point_dir = run_dir / "points" / f"{budget}"
        meta_path = point_dir / "meta.json"
        if not meta_path.is_file():
            t0 = time.time()
            trainer = OPDTrainer(
                copy.deepcopy(cmp.student),
                cmp.teacher,
                _opd_env_fn(cmp, cfg.macro_steps_per_trajectory),
                config=cfg,
                out_dir=run_dir,
                resume=True,
                progress=cmp.progress,
                screen=c.opd_screen,
            )
            todo = cfg.iterations if method == "opd_fixed" else r
            if trainer.iteration > todo:
                raise ValueError(
                    f"{run_dir} is already past {todo} iterations but point {key} is missing; "
                    "delete the run folder"
                )
            trainer.train(max_iterations=todo - trainer.iteration)
            selection = json.loads((run_dir / "selected" / "selection.json").read_text())
            prev = _previous_wall(run_dir, budget)
            rec = _opd_train_record(
                trainer.history[-1], selection["selected"], prev + time.time() - t0
            )
            point_dir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(
                run_dir / "selected" / "adapters.safetensors", point_dir / "adapters.safetensors"
            )
            _atomic_json(meta_path, rec)
        rec = json.loads(meta_path.read_text())
        model = cmp.adapted(
            point_dir / "adapters.safetensors", rank=cfg.lora_rank, alpha=cfg.lora_alpha
        )
        from torchrl_wamopd.modules import WAMPolicy

        ev = cmp.evaluate(key, WAMPolicy(model))
        cmp.add_point(key, method, budget, rec, ev)
        bar.update(1)


def _previous_wall(run_dir: Path, budget: int) -> float:
    """Training wall time of the run's largest finished point below ``budget``."""
    best, wall = -1, 0.0
    for meta in (run_dir / "points").glob("*/meta.json"):
        b = int(meta.parent.name)
        if best < b < budget:
            best, wall = b, float(json.loads(meta.read_text()).get("train_wall_s", 0.0))
    return wall


def _run_ppo_student(cmp: _Comparison, bar) -> None:
    from torchrl_wamopd.baselines import train_student_ppo
    from torchrl_wamopd.modules import WAMPolicy

    c = cmp.config
    run_dir = cmp.out / "runs" / "ppo_student"
    for r in c.wam_rounds(cmp.chunk):
        budget = r * c.round_env_steps(cmp.chunk)
        key = _key("ppo_student", budget)
        if cmp.done(key):
            bar.update(1)
            continue
        point_dir = run_dir / "points" / f"{budget}"
        meta_path = point_dir / "meta.json"
        cfg = c.student_ppo_config(r * c.opd_contexts)
        if not meta_path.is_file():
            t0 = time.time()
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
            )
            steps = int(summary["frames"]) * cmp.chunk
            rec = {
                "env_steps_train": steps,
                "env_steps_selection": 0,
                "env_steps": steps,
                "iterations": int(summary["iterations"]),
                "train_wall_s": round(_previous_wall(run_dir, budget) + time.time() - t0, 2),
            }
            point_dir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(
                run_dir / "lora_adapters.safetensors", point_dir / "adapters.safetensors"
            )
            _atomic_json(meta_path, rec)
        rec = json.loads(meta_path.read_text())
        model = cmp.adapted(
            point_dir / "adapters.safetensors", rank=cfg.lora_rank, alpha=cfg.lora_alpha
        )
        # the deterministic PPO policy is the Gaussian's mean: the adapted student's chunk
        ev = cmp.evaluate(key, WAMPolicy(model))
        cmp.add_point(key, "ppo_student", budget, rec, ev)
        bar.update(1)


def _run_ppo_scratch(cmp: _Comparison, bar) -> None:
    from torchrl_wamopd.baselines import load_ppo_actor, load_ppo_checkpoint, train_ppo

    c = cmp.config
    run_dir = cmp.out / "runs" / "ppo_scratch"
    for budget in c.scratch_budgets():
        key = _key("ppo_scratch", budget)
        if cmp.done(key):
            bar.update(1)
            continue
        point_dir = run_dir / "points" / f"{budget}"
        meta_path = point_dir / "meta.json"
        if not meta_path.is_file():
            t0 = time.time()
            resume = (run_dir / "checkpoint.pt").is_file()
            if resume and int(load_ppo_checkpoint(run_dir)["frames"]) > budget:
                raise ValueError(f"{run_dir} is already past point {key}; delete the run folder")
            summary = train_ppo(
                c.scratch_ppo_config(budget), out_dir=run_dir, resume=resume, progress=cmp.progress
            )
            rec = {
                "env_steps_train": int(summary["frames"]),
                "env_steps_selection": 0,
                "env_steps": int(summary["frames"]),
                "iterations": int(summary["iterations"]),
                "train_wall_s": round(_previous_wall(run_dir, budget) + time.time() - t0, 2),
            }
            point_dir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(run_dir / "checkpoint.pt", point_dir / "checkpoint.pt")
            _atomic_json(meta_path, rec)
        rec = json.loads(meta_path.read_text())
        env = cmp._state_env_fn()()
        try:
            actor = load_ppo_actor(point_dir / "checkpoint.pt", env=env)
        finally:
            env.close()
        ev = cmp.evaluate(key, actor, state_env=True)
        cmp.add_point(key, "ppo_scratch", budget, rec, ev)
        bar.update(1)


def _check_pairing(cmp: _Comparison) -> dict[str, Any]:
    """First observations of every WAM point equal the released student's, unit by unit."""
    ref = {(u["seed"], str(u["bank"])): u["first_obs_sha256"]
           for u in cmp.record["references"]["released"]["units"]}  # fmt: skip
    broken = []
    for key, p in list(cmp.record["points"].items()) + list(cmp.record["references"].items()):
        if p.get("env") != "wam":
            continue
        for u in p["units"]:
            if ref.get((u["seed"], str(u["bank"]))) != u["first_obs_sha256"]:
                broken.append(f"{key} seed {u['seed']} bank {u['bank']}")
    if broken:
        raise ValueError(
            f"pairing broken: first observations differ from the released student's on {broken[:5]}"
        )
    state = [p for p in cmp.record["points"].values() if p.get("env") == "state"]
    out: dict[str, Any] = {"wam_first_obs_equal": True}
    if state:
        hashes = {}
        for p in state:
            for u in p["units"]:
                hashes.setdefault((u["seed"], str(u["bank"])), set()).add(u["first_obs_sha256"])
        out["state_first_obs_equal"] = all(len(h) == 1 for h in hashes.values())
        if "scene_check" not in cmp.record:
            wam_env, st_env = cmp._wam_env_fn()(), cmp._state_env_fn()()
            try:
                cmp.record["scene_check"] = scene_pairing_check(
                    wam_env, st_env, cmp.config.eval_seeds
                )
            finally:
                wam_env.close()
                st_env.close()
        out["scene_check"] = cmp.record["scene_check"]
        if not out["scene_check"]["equal"]:
            raise ValueError(f"state and WAM envs build different scenes: {out['scene_check']}")
    return out


def _paired_all(cmp: _Comparison):
    """One :class:`PairedResult` over the references and every point (reference: released)."""
    from torchrl_wamopd.evaluation import PairedResult

    entries = {**cmp.record["references"], **cmp.record["points"]}
    names = ["released", *[k for k in entries if k != "released"]]
    by_unit: dict[tuple, dict] = {}
    order = []
    for name in names:
        for u in entries[name]["units"]:
            uk = (u["seed"], str(u["bank"]))
            if uk not in by_unit:
                by_unit[uk] = {"task": cmp.config.task, "seed": u["seed"], "bank": u["bank"],
                               "outcomes": {}}  # fmt: skip
                order.append(uk)
            by_unit[uk]["outcomes"][name] = {
                f: u.get(f) for f in ("success", "progress", "macro_steps", "first_obs_sha256")
            }
    config = {
        "tasks": [cmp.config.task],
        "policies": names,
        "reference": "released",
        "seeds": cmp.config.eval_seeds,
        "banks": list(cmp.config.banks),
        "note": "joined from per-point paired evaluations (torchrl_wamopd.compare)",
    }
    return PairedResult(config, [by_unit[k] for k in order])


def _summarise(cmp: _Comparison) -> None:
    """Add CIs, McNemar vs released, env steps to the teacher and the OPD / PPO ratios."""
    from torchrl_wamopd.evaluation import clopper_pearson

    rec = cmp.record
    paired = _paired_all(cmp)
    paired.to_json(cmp.out / "paired_all.json")
    for name, p in {**rec["references"], **rec["points"]}.items():
        p["ci_low"], p["ci_high"] = clopper_pearson(p["successes"], p["n_units"])
        if name != "released":
            comp = paired.compare(name)
            p["vs_released"] = {
                k: comp[k]
                for k in (
                    "difference",
                    "discordant_better",
                    "discordant_worse",
                    "mcnemar_p",
                    "ci_low",
                    "ci_high",
                )  # fmt: skip
            }
    teacher = rec["references"]["teacher"]["success_rate"]
    released = rec["references"]["released"]["success_rate"]
    reach = {}
    for m in METHODS:
        pts = [p for p in rec["points"].values() if p["method"] == m]
        if pts:
            reach[m] = steps_to_reach(pts, teacher)
    ratios = {}
    if "ppo_scratch" in reach:
        for m in ("opd_fixed", "opd_iterative"):
            if m in reach:
                value, text = _ratio_text(reach[m], reach["ppo_scratch"])
                ratios[f"{m}/ppo_scratch"] = {"value": value, "text": text}
    rec["teacher_success_rate"] = teacher
    rec["released_success_rate"] = released
    rec["steps_to_teacher"] = reach
    rec["ratios"] = ratios
    rec["pairing"] = _check_pairing(cmp)


def run_comparison(
    config: CompareConfig,
    *,
    out_dir: str | Path,
    progress: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """Run (or resume) the whole comparison and write its report; returns the JSON record.

    Args:
        config: what to run.

    Keyword Args:
        out_dir: the output folder (see the module docstring for its contents).
        progress: tqdm bars (one over all points, and those of each stage).
        command: the command line that made the run, written into the report.

    Returns:
        The content of ``compare.json``: ``config``, ``references`` (teacher,
        released), ``points`` (``"method@budget"`` -> env steps, wall times,
        successes, CIs, McNemar vs released, per-unit outcomes),
        ``steps_to_teacher``, ``ratios``, ``pairing``, ``method_wall_s`` and
        ``invocations`` (command, points run and wall time of every call).

    Examples:
        >>> cfg = CompareConfig(num_seeds=2, banks=(0,), max_macro_steps=2, wam_budgets=(8,),
        ...                     opd_contexts=4, opd_trajectories=2, ppo_frames=100)
        >>> run_comparison(cfg, out_dir="/tmp/cmp_doc")  # doctest: +SKIP
    """
    from tqdm.auto import tqdm

    from torchrl_wamopd.modules import WAMPolicy

    t_start = time.time()
    with _threads(config.num_threads), contextlib.ExitStack() as stack:
        cmp = _Comparison(config, out_dir, progress)
        c = cmp.config
        keys = cmp.expected_keys()
        pending = [k for k in keys if not cmp.done(k)]
        if pending or ("ppo_scratch" in c.methods and "scene_check" not in cmp.record):
            stack.enter_context(_renderer_kept_alive(c.task))
        bar = tqdm(total=len(keys), desc="compare: points", unit="pt", disable=not progress)
        walls = cmp.record.setdefault("method_wall_s", {})
        try:
            for name, model in (("released", cmp.student), ("teacher", cmp.teacher)):
                if not cmp.done(name):
                    ev = cmp.evaluate(name, WAMPolicy(model))
                    cmp.record["references"][name] = {"method": name, "env_steps": 0, **ev}
                    cmp.save()
                bar.update(1)
            for m in c.methods:
                if all(cmp.done(k) for k in keys if k.startswith(m + "@")):
                    bar.update(sum(k.startswith(m + "@") for k in keys))
                    continue
                t0 = time.time()
                bar.set_description(f"compare: {m}")
                if m in ("opd_fixed", "opd_iterative"):
                    _run_opd(cmp, m, bar)
                elif m == "ppo_student":
                    _run_ppo_student(cmp, bar)
                else:
                    _run_ppo_scratch(cmp, bar)
                walls[m] = round(walls.get(m, 0.0) + time.time() - t0, 2)
                cmp.save()
        finally:
            bar.close()
        _summarise(cmp)
        cmp.record.setdefault("invocations", []).append(
            {
                "command": command,
                "points_run": len(pending),
                "wall_s": round(time.time() - t_start, 2),
            }
        )
        cmp.save()
        write_compare_report(cmp.record, cmp.out)
    return cmp.record


# ----------------------------------------------------------------------------- report


def _fmt_steps(n: int | None) -> str:
    return "-" if n is None else f"{int(n):,}"


def _reach_text(r: dict[str, Any]) -> str:
    if r["reached"]:
        return f"{r['env_steps']:,} env steps"
    return f"not reached within {r['max_env_steps']:,}"


def write_compare_report(record: dict[str, Any], out_dir: str | Path) -> dict[str, Path]:
    """Write ``compare.md`` and ``compare.png`` from a :func:`run_comparison` record.

    Args:
        record: the ``compare.json`` content (after the summary step).
        out_dir: where to write.

    Returns:
        ``{"markdown": path, "plot": path}``.

    Examples:
        >>> import tempfile
        >>> unit = lambda s: {"seed": 0, "bank": 0, "success": s}
        >>> ref = lambda k: {"successes": k, "n_units": 1, "success_rate": float(k),
        ...                  "ci_low": 0.0, "ci_high": 1.0, "env_steps": 0, "units": [unit(k)]}
        >>> rec = {"config": {"task": "T", "num_seeds": 1, "banks": [0]},
        ...        "references": {"teacher": ref(1), "released": ref(0)},
        ...        "points": {"ppo_scratch@100": {"method": "ppo_scratch", "budget": 100,
        ...            "env_steps": 100, "env_steps_train": 100, "env_steps_selection": 0,
        ...            "train_wall_s": 1.0, "eval_wall_s": 1.0, **ref(1),
        ...            "vs_released": {"difference": 1.0, "mcnemar_p": 1.0}}},
        ...        "steps_to_teacher": {"ppo_scratch": {"reached": True, "env_steps": 100,
        ...                                             "max_env_steps": 100}},
        ...        "ratios": {}, "method_wall_s": {"ppo_scratch": 2.0}}
        >>> sorted(write_compare_report(rec, tempfile.mkdtemp()))
        ['markdown', 'plot']
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = record["config"]
    refs, points = record["references"], record["points"]
    n_units = refs["released"]["n_units"]
    lines = [
        f"# OPD vs PPO at matched env-step budgets: {cfg['task']}",
        "",
        f"Held-out units: {n_units} ({cfg['num_seeds']} scene seeds x {len(cfg['banks'])} noise "
        "banks), exact pairing; one env step = one ManiSkill control step (a macro-step of "
        "chunk H counts H)." + _horizon_text(record),
        "",
        "| method | budget (train env steps) | env steps used (train + selection) | success | "
        "95% CI (Clopper-Pearson) | vs released: diff | McNemar p | train wall |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def row(name: str, p: dict[str, Any], budget: str, used: str, wall: str) -> str:
        vs = p.get("vs_released")
        diff = "-" if vs is None else f"{100 * vs['difference']:+.1f} pp"
        pval = "-" if vs is None else f"{vs['mcnemar_p']:.3g}"
        return (
            f"| {name} | {budget} | {used} | {100 * p['success_rate']:.1f}% "
            f"({p['successes']}/{p['n_units']}) | [{100 * p['ci_low']:.1f}, "
            f"{100 * p['ci_high']:.1f}]% | {diff} | {pval} | {wall} |"
        )

    lines.append(row(LABELS["teacher"], refs["teacher"], "reference", "-", "-"))
    lines.append(row(LABELS["released"], refs["released"], "reference", "-", "-"))
    ordered = sorted(points.values(), key=lambda p: (METHODS.index(p["method"]), p["budget"]))
    for p in ordered:
        used = f"{p['env_steps']:,}"
        if p.get("env_steps_selection"):
            used = f"{p['env_steps']:,} ({p['env_steps_train']:,} + {p['env_steps_selection']:,})"
        lines.append(
            row(LABELS[p["method"]], p, f"{p['budget']:,}", used, f"{p['train_wall_s']:.0f} s")
        )
    teacher = refs["teacher"]["success_rate"]
    lines += [
        "",
        f"Env steps each method needs to reach the released teacher's success "
        f"({100 * teacher:.1f}%; first evaluated budget at or above it):",
        "",
    ]
    for m, r in record.get("steps_to_teacher", {}).items():
        lines.append(f"- {LABELS[m]}: {_reach_text(r)}")
    if refs["released"]["success_rate"] >= teacher:
        lines.append(
            "- note: the released student already matches the teacher on these units, so "
            "'reaching the teacher' says little here"
        )
    for name, r in record.get("ratios", {}).items():
        lines.append(f"- ratio {name.replace('/', ' / ')} (env steps to the teacher): {r['text']}")
    walls = record.get("method_wall_s", {})
    if walls:
        lines += ["", "Wall time per method (training + evaluation, this machine): " + ", ".join(
            f"{LABELS[m]} {w:.0f} s" for m, w in walls.items()
        )]  # fmt: skip
    release = record.get("release")
    if release:
        lines += ["", f"Release: {release.get('path') or 'packaged ' + release['task']}."]
    runs = [r for r in record.get("invocations", []) if r.get("points_run")]
    if runs:
        lines += ["", "Made by (wall time, points run):", ""]
        lines += [f"    {r['command'] or '(run_comparison)'}  # {r['wall_s']:.0f} s, "
                  f"{r['points_run']} points" for r in runs]  # fmt: skip
    pairing = record.get("pairing", {})
    if pairing:
        lines += ["", f"Pairing checks: {json.dumps(pairing)}"]
    lines += [
        "",
        "OPD env steps include its calibration and screening (checkpoint selection) roll-outs; "
        "PPO runs are evaluated at their last checkpoint of each budget, without selection. "
        "PPO from scratch acts on state observations with the same control-step horizon; its "
        "noise banks repeat one deterministic episode.",
    ]
    md = out / "compare.md"
    md.write_text("\n".join(lines) + "\n")
    png = _plot_curves(record, out / "compare.png")
    return {"markdown": md, "plot": png}


def _horizon_text(record: dict[str, Any]) -> str:
    res, h = record.get("resolved_config"), record.get("chunk")
    if not res or not h:
        return ""
    t = int(res["max_macro_steps"])
    return (
        f" Episodes: {t} macro-steps = {t * h} control steps (H = {h}) for every policy. "
        f"OPD: {res['opd_contexts']} contexts from {res['opd_trajectories']} trajectories per "
        f"package / round, lr {res['opd_lr']:g}."
    )


def _plot_curves(record: dict[str, Any], path: Path) -> Path:
    from torchrl_wamopd.evaluation.plots import _pyplot

    plt = _pyplot()
    refs, points = record["references"], record["points"]
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    xs_all = [p["env_steps"] for p in points.values()] or [1]
    colors = {"opd_fixed": "C0", "opd_iterative": "C2", "ppo_student": "C3", "ppo_scratch": "C1"}
    markers = {"opd_fixed": "*", "opd_iterative": "o", "ppo_student": "s", "ppo_scratch": "^"}
    for m in METHODS:
        pts = sorted((p for p in points.values() if p["method"] == m), key=lambda p: p["env_steps"])
        if not pts:
            continue
        x = [max(p["env_steps"], 1) for p in pts]
        y = [100 * p["success_rate"] for p in pts]
        lo = [100 * (p["success_rate"] - p["ci_low"]) for p in pts]
        hi = [100 * (p["ci_high"] - p["success_rate"]) for p in pts]
        ax.errorbar(x, y, yerr=[lo, hi], color=colors[m], marker=markers[m],
                    ms=10 if m == "opd_fixed" else 6, capsize=3, lw=1.5, elinewidth=1,
                    alpha=0.85, label=LABELS[m])  # fmt: skip
    for name, style in (("teacher", "--"), ("released", ":")):
        r = refs[name]
        ax.axhline(100 * r["success_rate"], color="k", ls=style, lw=1.2,
                   label=f"{LABELS[name]} ({100 * r['success_rate']:.0f}%)")  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlim(min(xs_all) / 1.5, max(xs_all) * 1.5)
    ax.set_ylim(-5, 105)
    ax.set_xlabel("env steps (ManiSkill control steps)")
    ax.set_ylabel("held-out success (%)")
    n = refs["released"]["n_units"]
    ax.set_title(f"{record['config']['task']}: success vs env steps ({n} paired units, 95% CIs)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- CLI


def add_compare_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the options of ``wamopd compare`` / ``examples/compare_opd_vs_ppo.py``.

    Examples:
        >>> p = add_compare_arguments(argparse.ArgumentParser())
        >>> args = p.parse_args(["--seeds", "2", "--wam-budgets", "1280", "--ppo-frames", "4000"])
        >>> cfg = compare_config_from_args(args)
        >>> cfg.num_seeds, cfg.wam_budgets, cfg.ppo_frames, cfg.methods == METHODS
        (2, (1280,), 4000, True)
    """
    d = CompareConfig()
    a = parser.add_argument
    a("--task", default=d.task, help="ManiSkill task with a packaged release")
    a("--release", default=None, help="release folder (default: the task's packaged one)")
    a("--seeds", type=int, default=d.num_seeds, help="held-out scene seeds (x banks = units)")
    a("--first-seed", type=int, default=d.first_seed, help="offset from EVAL_SEED_BASE")
    a("--banks", type=int, nargs="+", default=list(d.banks), help="locked noise banks")
    a("--max-macro-steps", type=int, default=d.max_macro_steps, help="eval episode length")
    a("--methods", nargs="+", default=list(d.methods), choices=list(METHODS))
    a("--wam-budgets", type=int, nargs="+", default=list(d.wam_budgets),
      help="env-step budgets of OPD iterative and PPO post-training (rounded to OPD rounds)")  # fmt: skip
    a("--opd-trajectories", type=int, default=d.opd_trajectories)
    a("--opd-contexts", type=int, default=d.opd_contexts)
    a("--opd-epochs", type=int, default=d.opd_epochs)
    a("--opd-batch-size", type=int, default=d.opd_batch_size)
    a("--opd-lr", type=float, default=d.opd_lr)
    a("--opd-calibration", type=int, default=d.opd_calibration_trajectories,
      help="OPD calibration trajectories")  # fmt: skip
    a("--no-opd-screen", action="store_true", help="OPD without screening selection")
    a("--beta-schedule", default=d.iterative_beta_schedule,
      choices=["none", "constant", "exponential"], help="OPD iterative DAgger mixing")  # fmt: skip
    a("--beta0", type=float, default=d.iterative_beta0)
    a("--ppo-student-reward", choices=["dense", "sparse"], default=d.ppo_student_reward)
    a("--ppo-student-lr", type=float, default=d.ppo_student_lr)
    a("--ppo-budgets", type=int, nargs="*", default=[],
      help="PPO-from-scratch budgets (default: --ppo-points log-spaced up to --ppo-frames)")  # fmt: skip
    a("--ppo-frames", type=int, default=d.ppo_frames)
    a("--ppo-points", type=int, default=d.ppo_points)
    a("--ppo-frames-per-batch", type=int, default=d.ppo_frames_per_batch)
    a("--ppo-minibatches", type=int, default=d.ppo_num_minibatches)
    a("--seed", type=int, default=d.seed, help="seeds every training run")
    a("--threads", type=int, default=d.num_threads, help="torch intra-op threads")
    a("--out", default="outputs/compare", help="output folder (a rerun resumes it)")
    a("--no-progress", action="store_true", help="hide progress bars")
    return parser


def compare_config_from_args(args: argparse.Namespace) -> CompareConfig:
    """The :class:`CompareConfig` that :func:`add_compare_arguments` flags describe."""
    return CompareConfig(
        task=args.task,
        release=args.release,
        num_seeds=args.seeds,
        first_seed=args.first_seed,
        banks=tuple(args.banks),
        max_macro_steps=args.max_macro_steps,
        methods=tuple(args.methods),
        wam_budgets=tuple(args.wam_budgets),
        opd_trajectories=args.opd_trajectories,
        opd_contexts=args.opd_contexts,
        opd_epochs=args.opd_epochs,
        opd_batch_size=args.opd_batch_size,
        opd_lr=args.opd_lr,
        opd_screen=not args.no_opd_screen,
        opd_calibration_trajectories=args.opd_calibration,
        iterative_beta_schedule=args.beta_schedule,
        iterative_beta0=args.beta0,
        ppo_student_reward=args.ppo_student_reward,
        ppo_student_lr=args.ppo_student_lr,
        ppo_budgets=tuple(args.ppo_budgets),
        ppo_frames=args.ppo_frames,
        ppo_points=args.ppo_points,
        ppo_frames_per_batch=args.ppo_frames_per_batch,
        ppo_num_minibatches=args.ppo_minibatches,
        seed=args.seed,
        num_threads=args.threads,
    )


def print_summary(record: dict[str, Any], out_dir: str | Path) -> None:
    """Print the Markdown table, the env steps to the teacher and the ratios."""
    out = Path(out_dir)
    print((out / "compare.md").read_text())
    print(f"report: {out / 'compare.md'}, {out / 'compare.json'}, {out / 'compare.png'}")
