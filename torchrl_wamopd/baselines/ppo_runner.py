"""The one PPO runner: :class:`PPOTrainer`, PPO on ``torchrl.trainers.Trainer`` and its hooks.

Both baselines run through it: PPO from scratch on state observations
(:class:`~torchrl_wamopd.baselines.ppo.StatePPOTrainer`) and PPO post-training of a
WAM student (:class:`~torchrl_wamopd.baselines.ppo_student.StudentPPOTrainer`). A
subclass builds the networks and the envs and says what its checkpoint holds; the
runner owns the rest:

* **budgets in env control steps**: ``Trainer.total_frames`` and
  ``Trainer.collected_frames`` count simulator (control) steps; a TorchRL step of
  the student's env is one macro-step of ``H`` control steps, which the Trainer's
  ``frame_skip = H`` accounts for (one macro-step counts ``H``, also when an episode
  ends inside the chunk);
* hooks: ``batch_process`` (learning-rate annealing, episode statistics, GAE, the
  batch into a replay buffer that samples without replacement),
  ``process_optim_batch`` / ``post_epoch`` (``num_epochs = update_epochs`` epochs of
  ``num_minibatches`` minibatches, the target-KL rule), the :class:`~torchrl_wamopd.baselines.ppo_parts.PPOStepper`
  optimisation step, ``post_steps`` (weights to the collector, evaluation, logging,
  checkpoint), ``shutdown`` (a last checkpoint when stopped between iterations);
* **one resume rule** (:func:`read_resume_state`): a run folder is resumed only with
  the config stored in it (its checkpoint and its ``config.json``), up to
  :data:`RESUME_FREE`; the check comes before anything is written;
* checkpoints: one ``checkpoint.pt`` of state dicts and counters
  (``torch.load(..., weights_only=True)``), replaced atomically.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import EnvBase
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from torchrl.record.loggers import get_logger
from torchrl.trainers import Trainer

from torchrl_wamopd.baselines.ppo_parts import (
    PPOStepper,
    episode_stats,
    evaluate_policy,
    make_collector,
)
from torchrl_wamopd.models._checkpoint import load_torch_file
from torchrl_wamopd.utils.io import atomic_write_bytes, atomic_write_json, read_json

__all__ = ["RESUME_FREE", "PPOParts", "PPOTrainer", "check_resume_config", "read_resume_state"]

CHECKPOINT_NAME = "checkpoint.pt"
#: Config fields a resumed run may change: the budget, evaluation, checkpoint cadence, threads.
RESUME_FREE = ("total_frames", "eval_every", "eval_at_start", "eval_episodes",
               "checkpoint_every", "num_threads")  # fmt: skip
BUDGET_UNITS = ("env_steps", "macro_steps")


def _plain(value: Any) -> Any:
    """``value`` as JSON gives it back (tuples become lists), for comparing configs."""
    return json.loads(json.dumps(value))


def check_resume_config(stored: dict, requested: dict, path: str | Path) -> None:
    """Refuses a requested config that differs from the one stored in ``path`` beyond :data:`RESUME_FREE`.

    Raises:
        ValueError: naming ``path``, the differing fields and both values.

    Examples:
        >>> check_resume_config({"lr": 1e-4, "total_frames": 8}, {"lr": 1e-4, "total_frames": 16}, "c.pt")
        >>> check_resume_config({"lr": 1e-4}, {"lr": 5e-4}, "run/checkpoint.pt")
        Traceback (most recent call last):
        ...
        ValueError: resume: config differs from the one stored in 'run/checkpoint.pt' in ['lr']: ...
    """
    if not isinstance(stored, dict):
        raise ValueError(
            f"resume: {str(path)!r} stores no config object, got {type(stored).__name__}"
        )
    diff = sorted(k for k in set(stored) | set(requested)
                  if k not in RESUME_FREE and _plain(stored.get(k)) != _plain(requested.get(k)))  # fmt: skip
    if diff:
        values = "; ".join(
            f"{k}: stored {stored.get(k, '<absent>')!r}, requested {requested.get(k, '<absent>')!r}"
            for k in diff
        )
        raise ValueError(
            f"resume: config differs from the one stored in {str(path)!r} in {diff}: {values} "
            f"(only {list(RESUME_FREE)} may change; use another output folder for another config)"
        )


def read_resume_state(
    path: str | Path, config, *, kind: str, budget_unit: str, legacy_unit: str
) -> dict[str, Any]:
    """The checkpoint to resume from, once the run folder's stored config allows it.

    The folder's checkpoint and, when present, its ``config.json`` must hold
    ``config`` up to :data:`RESUME_FREE` (:func:`check_resume_config`), and the
    checkpoint must have counted its budget in ``budget_unit`` (a checkpoint that
    records none used ``legacy_unit``). Nothing is written.

    Args:
        path: the ``checkpoint.pt``.
        config: the requested config (a dataclass with ``to_dict()``).

    Keyword Args:
        kind: what the checkpoint is, for messages (``"PPO"``, ``"student-PPO"``).
        budget_unit: the unit the resumed run reads its config's budgets in.
        legacy_unit: the unit of checkpoints written before checkpoints recorded it.

    Raises:
        ValueError: no checkpoint at ``path``; another config; another budget unit.
    """
    path = Path(path)
    state = load_torch_file(path, what=f"{kind} checkpoint")
    if not isinstance(state, dict) or "config" not in state:
        raise ValueError(f"{kind} checkpoint {str(path)!r} holds no 'config'")
    requested = config.to_dict()
    check_resume_config(state["config"], requested, path)
    stored_json = path.parent / "config.json"
    if stored_json.is_file():
        check_resume_config(read_json(stored_json, what="run config"), requested, stored_json)
    unit = state.get("budget_unit", legacy_unit)
    if unit != budget_unit:
        raise ValueError(
            f"resume: {str(path)!r} counted its budgets (total_frames, frames_per_batch) in "
            f"{unit}, this run reads them in {budget_unit}; resume with budget_unit={unit!r}"
        )
    return state


@dataclasses.dataclass
class PPOParts:
    """What a PPO variant hands :class:`PPOTrainer` (built by its ``_build``).

    Attributes:
        actor: the :class:`~torchrl.modules.ProbabilisticActor` the loss trains.
        critic: the value operator.
        env_fn: picklable zero-argument factory of the training env.
        eval_env: the evaluation env (seeded by the trainer, closed after training).
        frames_per_batch: TorchRL frames (env steps of ``env_fn``'s env) per iteration.
        total_env_steps: the budget, in env control steps.
        frame_skip: control steps per TorchRL frame (the student's chunk ``H``; 1 for state).
        num_workers: env processes of the collector.
        functional_loss: ``ClipPPOLoss(functional=...)`` (``False`` keeps a peft model as is).
    """

    actor: Any
    critic: Any
    env_fn: Callable[[], EnvBase]
    eval_env: EnvBase
    frames_per_batch: int
    total_env_steps: int
    frame_skip: int = 1
    num_workers: int = 1
    functional_loss: bool = True


class PPOTrainer(Trainer):
    """PPO (ClipPPOLoss on GAE advantages) on TorchRL's Trainer; budgets in env control steps.

    Subclasses set the class attributes, store their inputs, call
    ``super().__init__`` and implement :meth:`_build`, :meth:`_param_groups`,
    :meth:`_ppo_state` and :meth:`_load_ppo_state` (and, if need be,
    :meth:`_check_inputs`, :meth:`_collection_policy`, :meth:`_eval_policy`,
    :meth:`_after_save`, :meth:`_log_std`, :meth:`_summary_extras`).

    ``__init__`` applies the resume rule (:func:`read_resume_state`) before it writes
    ``config.json`` or builds anything; :meth:`train` collects and updates until the
    budget and returns the run's summary (also written to ``summary.json``). The
    logger's step, the history's ``"env_steps"``, the checkpoint's ``"env_steps"`` and
    the summary's ``"env_steps"`` and ``"steps_per_s"`` are env control steps;
    ``"frames"`` there counts TorchRL frames (equal for state PPO, macro-steps for the student).

    Args:
        config: the variant's config (shared fields: ``total_frames``, ``num_minibatches``,
            ``update_epochs``, ``gamma``, ``gae_lambda``, ``clip_epsilon``, ``vf_coeff``,
            ``max_grad_norm``, ``target_kl``, ``seed``, ``eval_*``, ``checkpoint_every``,
            ``logger``; optionally ``entropy_coeff``, ``anneal_lr``, ``eval_at_start``).

    Keyword Args:
        out_dir: the run folder.
        resume: continue from ``out_dir``'s checkpoint.
        progress: a tqdm bar over env control steps.
    """

    experiment_name = "ppo"  # the logger's experiment folder
    checkpoint_kind = "PPO"  # for messages
    length_key = "step_count"  # the episode-length entry of the env
    eval_max_steps = 1000  # cap of one evaluation episode, in env (TorchRL) steps
    budget_unit = "env_steps"  # how the config's budgets are read
    legacy_unit = "env_steps"  # the unit of checkpoints that record none

    def __init__(self, config, *, out_dir: str | Path, resume: bool = False, progress: bool = True):
        self.config = config
        self.out_dir = out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.checkpoint_path = out / CHECKPOINT_NAME
        if self.budget_unit not in BUDGET_UNITS:
            raise ValueError(f"budget_unit must be one of {BUDGET_UNITS}, got {self.budget_unit!r}")
        state = None
        if resume:  # before anything is written: a refused resume leaves the folder as it was
            state = read_resume_state(self.checkpoint_path, config, kind=self.checkpoint_kind,
                                      budget_unit=self.budget_unit, legacy_unit=self.legacy_unit)  # fmt: skip
        self._check_inputs()
        atomic_write_json(out / "config.json", config.to_dict())
        c = config
        self.parts = p = self._build()
        if not 1 <= c.update.num_minibatches <= p.frames_per_batch:
            raise ValueError(
                f"{type(c).__name__}.num_minibatches must be in [1, {p.frames_per_batch}] (the "
                f"TorchRL frames of one batch), got {c.update.num_minibatches}"
            )
        entropy = float(getattr(c, "entropy_coeff", 0.0))
        self.gae = GAE(
            gamma=c.update.gamma,
            lmbda=c.update.gae_lambda,
            value_network=p.critic,
            average_gae=False,
        )
        loss = ClipPPOLoss(
            p.actor,
            p.critic,
            clip_epsilon=c.update.clip_epsilon,
            entropy_bonus=entropy > 0,
            entropy_coeff=entropy if entropy > 0 else None,
            # CleanRL's value loss is vf_coef * 0.5 * (V - R)^2; TorchRL's "l2" has no 1/2
            critic_coeff=0.5 * c.update.vf_coeff,
            loss_critic_type="l2",
            normalize_advantage=True,
            functional=p.functional_loss,
        )
        groups = self._param_groups(loss)
        optimizer = torch.optim.Adam(groups, eps=1e-5)
        self._base_lrs = [g["lr"] for g in optimizer.param_groups]
        params = [q for g in groups for q in g["params"]]
        stepper = PPOStepper(
            params=params, max_grad_norm=c.update.max_grad_norm, target_kl=c.update.target_kl
        )
        self.iteration = self.frames = env_steps = 0
        if state is not None:
            self._load_ppo_state(state)
            optimizer.load_state_dict(state["optimizer"])
            self.iteration, self.frames = int(state["iteration"]), int(state["frames"])
            env_steps = int(state.get("env_steps", self.frames * p.frame_skip))
        logger = get_logger(
            c.run.logger, logger_name=str(out / "logs"), experiment_name=self.experiment_name
        )
        super().__init__(
            collector=None,  # built by train(), from the resumed counters
            total_frames=p.total_env_steps,
            frame_skip=p.frame_skip,
            optim_steps_per_batch=c.update.num_minibatches,
            loss_module=loss,
            optimizer=optimizer,
            optimization_stepper=stepper,
            logger=logger,
            clip_grad_norm=True,
            clip_norm=c.update.max_grad_norm,
            progress_bar=progress,
            num_epochs=c.update.update_epochs,
            log_interval=2**62,  # rows are logged by _end_iteration, at their env step
            # no save_trainer_file / checkpoint: TorchRL's trainer saving has nowhere to
            # write and never runs; the checkpoints are written by _end_iteration
            auto_log_optim_steps=False,
        )
        self.stepper = stepper
        self.collected_frames = env_steps
        self.replay_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(p.frames_per_batch),
            sampler=SamplerWithoutReplacement(drop_last=True),
            batch_size=p.frames_per_batch // c.update.num_minibatches,
        )
        self.replay_buffer.set_rng(torch.Generator().manual_seed(c.seed + self.iteration))
        p.eval_env.set_seed(c.seed + 10_000)
        self.history: list[dict[str, float]] = []
        self.initial_eval: dict[str, float] = {}
        self.final_eval: dict[str, float] = {}
        self._saved_iteration, self._in_iteration, self._kl_stop = self.iteration, False, False
        self.register_op("batch_process", self._write_batch)
        self.register_op("process_optim_batch", self._next_minibatch)
        self.register_op("post_epoch", self._end_epoch)
        self.register_op("post_steps", self._end_iteration)
        self.register_op("post_steps_log", self._progress_text)
        self.register_op("shutdown", self._on_shutdown)

    # ------------------------------------------------------------ the variant's part
    def _check_inputs(self) -> None:
        """Validates the variant's inputs (after the resume check, before anything is written)."""

    def _build(self) -> PPOParts:
        raise NotImplementedError

    def _param_groups(self, loss_module: ClipPPOLoss) -> list[dict[str, Any]]:
        raise NotImplementedError

    def _ppo_state(self) -> dict[str, Any]:
        """The networks' entries of the checkpoint (state dicts only)."""
        raise NotImplementedError

    def _load_ppo_state(self, state: dict[str, Any]) -> None:
        raise NotImplementedError

    def _collection_policy(self):
        return self.parts.actor

    def _eval_policy(self):
        return self.parts.actor

    def _after_save(self) -> None:
        """Runs after each checkpoint (e.g. files other tools read)."""

    def _log_std(self) -> float:
        raise NotImplementedError

    def _summary_extras(self) -> dict[str, Any]:
        return {}

    # ------------------------------------------------------------ hooks
    def _write_batch(self, batch: TensorDictBase) -> TensorDictBase:
        self.iteration += 1
        self._in_iteration, self._kl_stop = True, False
        if getattr(self.config, "anneal_lr", False):
            frac = 1.0 - (self.iteration - 1) / self._iterations_total
            for group, lr in zip(self.optimizer.param_groups, self._base_lrs):
                group["lr"] = frac * lr
        self._batch_frames = batch.numel()
        self.frames += self._batch_frames
        self._row = episode_stats(batch, self.length_key)
        with torch.no_grad():
            batch = self.gae(batch)
        self.replay_buffer.empty()
        self.replay_buffer.extend(batch.reshape(-1))
        self.stepper.reset_stats()
        return batch

    def _next_minibatch(self, batch: TensorDictBase) -> TensorDictBase:
        if self._kl_stop:  # the target-KL rule ended this batch's updates
            raise StopIteration
        return self.replay_buffer.sample()

    def _end_epoch(self) -> None:
        if not self._kl_stop:
            self._kl_stop = self.stepper.end_epoch(self.config.update.num_minibatches)

    def _end_iteration(self) -> None:
        c = self.config
        self.collector.update_policy_weights_()
        now = time.time()
        row = {"frames": float(self.frames), "env_steps": float(self.collected_frames), **self._row}
        row.update({f"train/{k}": v for k, v in self.stepper.stats().items()})
        row["train/log_std"] = self._log_std()
        row["train/lr"] = float(self.optimizer.param_groups[0]["lr"])
        row["time/steps_per_s"] = (
            self._batch_frames * self.frame_skip / max(now - self._t_last, 1e-9)
        )
        self._t_last = now
        last = self.collected_frames >= self.total_frames
        if (c.run.eval_every and self.iteration % c.run.eval_every == 0) or last:
            self.final_eval = self.evaluate()
            row.update({f"eval/{k}": v for k, v in self.final_eval.items()})
        for k, v in row.items():
            if k not in ("frames", "env_steps"):
                self.logger.log_scalar(k, v, step=self.collected_frames)
        self.history.append(row)
        if self.iteration % c.run.checkpoint_every == 0 or last:
            self.save_checkpoint()
        self._in_iteration = False

    def _progress_text(self, batch) -> dict[str, Any]:
        row = self.history[-1]
        keys = ("train/success_rate", "eval/success_rate")
        return {"log_pbar": True} | {
            k.replace("/", "_"): round(row[k], 3) for k in keys if k in row
        }

    def _on_shutdown(self) -> None:
        # stopped between iterations (e.g. interrupted while collecting): keep the last one;
        # inside an iteration the networks are half-updated, so the last checkpoint stays
        if not self._in_iteration and self._saved_iteration != self.iteration:
            self.save_checkpoint()

    # ------------------------------------------------------------ public
    def evaluate(self) -> dict[str, float]:
        """Success rate, return and length of the mean policy on ``config.run.eval_episodes`` episodes."""
        return evaluate_policy(
            self.parts.eval_env,
            self._eval_policy(),
            episodes=self.config.run.eval_episodes,
            max_steps=self.eval_max_steps,
        )

    def save_checkpoint(self) -> Path:
        """Writes ``checkpoint.pt`` (atomically): config, networks, optimiser, counters."""
        state = {
            "config": self.config.to_dict(),
            **self._ppo_state(),
            "optimizer": self.optimizer.state_dict(),
            "iteration": self.iteration,
            "frames": self.frames,
            "env_steps": int(self.collected_frames),
            "budget_unit": self.budget_unit,
        }
        buf = io.BytesIO()  # in memory: a full disk then raises OSError naming the file
        torch.save(state, buf)
        atomic_write_bytes(self.checkpoint_path, buf.getbuffer())
        self._after_save()
        self._saved_iteration = self.iteration
        return self.checkpoint_path

    @property
    def _iterations_total(self) -> int:
        return math.ceil(self.total_frames / (self.parts.frames_per_batch * self.frame_skip))

    def train(self) -> dict[str, Any]:
        """Collects and updates until ``total_env_steps``; returns (and writes) the summary.

        The summary holds ``task``, ``frames`` (TorchRL frames), ``env_steps`` (control
        steps), ``iterations``, ``wall_s``, ``steps_per_s`` (control steps per second of
        this call), ``initial_eval`` (before any update, when the config's
        ``eval_at_start``), ``final_eval``, the variant's entries and ``history`` (one
        dict of logged scalars per iteration, with ``frames`` and ``env_steps``).
        """
        c, p = self.config, self.parts
        t_start, steps_at_start = time.time(), int(self.collected_frames)
        try:
            if (
                getattr(c, "eval_at_start", False)
                and self.iteration == 0
                and c.run.eval_episodes > 0
            ):
                self.initial_eval = self.evaluate()
                for k, v in self.initial_eval.items():
                    self.logger.log_scalar(f"eval/{k}", v, step=0)
            remaining = math.ceil((self.total_frames - self.collected_frames) / self.frame_skip)
            if remaining > 0:
                # a resumed run draws fresh scenes rather than replaying the first iterations'
                self.collector = make_collector(
                    p.env_fn,
                    self._collection_policy(),
                    frames_per_batch=p.frames_per_batch,
                    total_frames=remaining,
                    num_workers=p.num_workers,
                    seed=c.seed + 1000 * self.iteration,
                )
                self._t_last = time.time()
                super().train()
        finally:
            p.eval_env.close()
        wall = time.time() - t_start
        summary = {
            "task": c.task,
            "frames": self.frames,
            "env_steps": int(self.collected_frames),
            "iterations": self.iteration,
            "wall_s": wall,
            "steps_per_s": (int(self.collected_frames) - steps_at_start) / max(wall, 1e-9),
            "initial_eval": self.initial_eval,
            "final_eval": self.final_eval,
            **self._summary_extras(),
            "history": self.history,
        }
        atomic_write_json(self.out_dir / "summary.json", summary)
        return summary
