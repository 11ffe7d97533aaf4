"""OPDTrainer: WAM-OPD as a TorchRL algorithm on ``torchrl.trainers.Trainer`` and its hooks.

One outer trainer iteration is one *epoch* over a fixed package (``mode="fixed_package"``,
the paper's recipe) or one *round* of fresh student collection, teacher labelling and
bounded updates (``mode="iterative"``, the paper's stated next step). Hooks:

* ``batch_process``       -- write fresh contexts into the replay buffer; the
  :class:`~torchrl_wamopd.transforms.TeacherLabeler` labels them on write;
* ``pre_epoch``           -- a permutation of the buffer drawn from ``(seed, iteration,
  epoch)``, so sampling is reproducible and resumable;
* ``process_optim_batch`` -- the next minibatch of that permutation (``StopIteration``
  ends the epoch);
* the optimisation stepper -- :class:`OPDOptimizationStepper` (OPD loss, gradient
  interaction diagnostic, clipping, AdamW on the LoRA parameters only);
* ``post_steps``          -- checkpoint (adapters, optimiser, RNG, buffer, config),
  screening evaluation, checkpoint selection, logging.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.trainers import Trainer
from torchrl.trainers.trainers import OptimizationStepper

from torchrl_wamopd.modules import (
    LockedNoiseBank,
    WAMPolicy,
    WorldActionModel,
    apply_joint_lora,
    has_lora,
    load_lora_adapters,
    lora_parameters,
    save_lora_adapters,
)
from torchrl_wamopd.objectives import OPDLoss, gradient_interaction
from torchrl_wamopd.trainers.config import OPDConfig, beta_at
from torchrl_wamopd.trainers.mixing import BetaMixingPolicy
from torchrl_wamopd.transforms.teacher_labeler import TeacherLabeler
from torchrl_wamopd.utils.io import atomic_dir, atomic_write_json, read_json

__all__ = ["OPDOptimizationStepper", "OPDTrainer", "make_logger"]

#: Entries of a collected context that OPD keeps (everything the student, the teacher
#: and the diagnostics read); pixels and the "next" sub-TensorDict are dropped.
_CONTEXT_KEYS = (
    ("history", "latents"),
    ("history", "actions"),
    ("history", "mask"),
    "proprio",
    "task_cond",
    "video_plan",
    "action_chunk",
    ("noise", "video"),
    ("noise", "action"),
    "scene_seed",
    "macro_step",
)


#: The file in ``checkpoints/`` naming the last complete checkpoint (written last).
_POINTER = "latest.json"
_STATE_KEYS = ("iteration", "optim_steps", "collected_frames", "env_steps", "epoch_counter",
               "stepper", "history")  # fmt: skip


def _mix_seed(*parts: int) -> int:
    """A 63-bit seed from integers (stable across processes)."""
    text = "|".join(str(int(p)) for p in parts)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


def make_logger(kind: str, out_dir: str | Path, *, exp_name: str = "opd"):
    """A TorchRL logger (``"csv"``, ``"tensorboard"`` or ``"wandb"``) writing under ``out_dir``.

    Examples:
        >>> import tempfile
        >>> make_logger("csv", tempfile.mkdtemp()).__class__.__name__
        'CSVLogger'
    """
    from torchrl.record.loggers import CSVLogger

    if kind == "csv":
        return CSVLogger(exp_name=exp_name, log_dir=str(out_dir))
    if kind == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name=exp_name, log_dir=str(out_dir))
    if kind == "wandb":
        from torchrl.record.loggers import WandbLogger

        return WandbLogger(exp_name=exp_name, save_dir=str(out_dir), offline=True)
    raise ValueError(f"logger must be 'csv', 'tensorboard' or 'wandb', got {kind!r}")


class OPDOptimizationStepper(OptimizationStepper):
    """One OPD optimiser step: loss, optional gradient-interaction diagnostic, update.

    Keyword Args:
        params: the trainable (LoRA) parameters.
        grad_interaction_every: compute the video/action gradient cosine every N steps
            (0 disables it).
        clip_norm: gradient-norm clipping (``None``: no clipping).

    A step whose loss or gradient norm is NaN / inf updates nothing; it is counted in
    ``skipped`` and logged as ``train/skipped_nonfinite``.
    """

    def __init__(
        self,
        *,
        params: list[torch.nn.Parameter],
        grad_interaction_every: int = 10,
        clip_norm: float | None = 1.0,
    ):
        self.params = list(params)
        self.grad_interaction_every = int(grad_interaction_every)
        self.clip_norm = clip_norm
        self.steps = 0
        self.skipped = 0  # steps skipped for a non-finite loss or gradient

    def step(self, trainer: Trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        losses = trainer.loss_module(sub_batch)
        metrics = {}
        if self.grad_interaction_every and self.steps % self.grad_interaction_every == 0:
            gi = gradient_interaction(losses, self.params)
            metrics["grad_cosine_video_action"] = torch.as_tensor(float(gi))
        total = sum(v for k, v in losses.items() if k.startswith("loss_"))
        if torch.isfinite(total):
            total.backward()
            if self.clip_norm is not None:
                gn = torch.nn.utils.clip_grad_norm_(self.params, self.clip_norm)
            else:
                gn = torch.sqrt(sum(p.grad.pow(2).sum() for p in self.params if p.grad is not None))
            if torch.isfinite(gn):
                trainer.optimizer.step()
            else:  # a non-finite gradient would poison AdamW's moments: skip the update
                self.skipped += 1
                metrics["skipped_nonfinite"] = torch.as_tensor(float(self.skipped))
        else:  # NaN / inf loss: no update (counted and logged, never propagated)
            gn = torch.tensor(float("nan"))
            self.skipped += 1
            metrics["skipped_nonfinite"] = torch.as_tensor(float(self.skipped))
        trainer.optimizer.zero_grad(set_to_none=True)
        self.steps += 1
        out = losses.detach().clone()
        out.set("loss_total", total.detach())
        out.set("grad_norm", torch.as_tensor(float(gn)))
        log = getattr(trainer, "_log_scalars", None)
        if log is not None:
            scalars = {k: v for k, v in out.items() if v.numel() == 1} | metrics
            log({f"train/{k}": float(v) for k, v in scalars.items()}, step=self.steps)
        # (the every-N metrics are logged, not returned: the Trainer averages the returned
        # entries over an epoch's steps and needs the same keys at every step)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "skipped": self.skipped}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.steps = int(state_dict.get("steps", 0))
        self.skipped = int(state_dict.get("skipped", 0))


class _OPDSource:
    """The trainer's data source: one item per outer iteration (epoch or round).

    A fresh item (``batch["fresh"]``) holds newly collected student contexts; a reused
    one (later epochs of a fixed package) is an empty marker: the data is in the buffer.
    """

    init_random_frames = 0

    def __init__(self, trainer: OPDTrainer):
        self._trainer = trainer

    def __iter__(self):
        t = self._trainer
        while t.iteration < min(t.config.iterations, t.stop_after):
            fresh = t.config.mode == "iterative" or len(t.replay_buffer) == 0
            if fresh:
                batch = t.collect(t.iteration)
            else:
                batch = TensorDict({}, batch_size=[t.config.contexts])
            batch.set_non_tensor("fresh", fresh)
            yield batch

    # The Trainer treats its collector as a TorchRL collector; these are all it needs.
    def shutdown(self, *args, **kwargs) -> None:
        return None

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        return seed

    def update_policy_weights_(self, *args, **kwargs) -> None:
        return None

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        return None


class OPDTrainer(Trainer):
    """On-policy distillation of a one-step WAM student from a frozen many-step teacher.

    The student acts (its deployment graph; optionally DAgger beta-mixed with the
    teacher in iterative mode), the :class:`~torchrl_wamopd.transforms.TeacherLabeler`
    labels exactly the histories it visited when they are written into a TorchRL
    replay buffer, and rank-``r`` JointLoRA adapters on the shared blocks are trained
    with :class:`~torchrl_wamopd.objectives.OPDLoss` (paper eq. objective).

    Checkpoints are written after each epoch (fixed package) or round (iterative):
    ``checkpoints/iter_XXX/{adapters.safetensors, optimizer.pt, rng.pt, state.json}`` and
    ``buffer/`` (the contexts added since the previous checkpoint; ``state.json`` lists
    the parts of the whole buffer), each built in a temporary folder and renamed into
    place, then ``checkpoints/latest.json`` names it. ``resume=True`` continues from the last
    complete one (an unreadable one is reported with its file and skipped for the one
    before) and ends with the same adapters as an uninterrupted run, wherever the
    previous run was killed. Every iteration the
    student is screened on ``config.screening_seeds`` and the best checkpoint by the
    predeclared order (success, then progress, then calibration loss) is copied to
    ``selected/adapters.safetensors``.

    Args:
        student: the released student (``sampler="consistency"``); JointLoRA is
            applied here if it has none.
        teacher: the frozen teacher (``sampler="euler"``).
        env_fn: factory of the env a WAM policy runs in (see
            :func:`~torchrl_wamopd.transforms.make_wam_env`); it must produce
            episodes of ``config.macro_steps_per_trajectory`` macro-steps at most.

    Keyword Args:
        config: the :class:`OPDConfig`.
        out_dir: run folder (config, logs, checkpoints, buffer, screening results).
        resume: continue from the last checkpoint in ``out_dir``.
        progress: tqdm progress bars.
        logger: a TorchRL logger (default: ``make_logger(config.logger, out_dir)``).
        screen: run the screening evaluation each iteration (disable for speed).
    """

    def __init__(
        self,
        student: WorldActionModel,
        teacher: WorldActionModel,
        env_fn: Callable[[], Any],
        *,
        config: OPDConfig | None = None,
        out_dir: str | Path,
        resume: bool = False,
        progress: bool = True,
        logger=None,
        screen: bool = True,
    ):
        config = config if config is not None else OPDConfig()
        if not isinstance(config, OPDConfig):
            raise TypeError(f"OPDTrainer config must be an OPDConfig, got {type(config).__name__}")
        for name, model in (("student", student), ("teacher", teacher)):
            if not isinstance(model, WorldActionModel):
                raise TypeError(
                    f"OPDTrainer {name} must be a WorldActionModel, got {type(model).__name__}"
                )
        if student is teacher:
            raise ValueError("OPDTrainer student and teacher must be two models, got the same one")
        if not callable(env_fn):
            raise TypeError(f"OPDTrainer env_fn must be an env factory (callable), got {env_fn!r}")
        if student.config.chunk != teacher.config.chunk or (
            student.noise_shapes != teacher.noise_shapes
        ):
            raise ValueError(
                f"OPDTrainer student and teacher disagree on their outputs: student "
                f"{student.noise_shapes}, teacher {teacher.noise_shapes}"
            )
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        cfg_path = out_dir / "config.json"
        if resume and cfg_path.exists():
            stored = OPDConfig.load(cfg_path)
            if stored != config:
                diff = {
                    k: (v, getattr(config, k))
                    for k, v in stored.to_dict().items()
                    if config.to_dict()[k] != v
                }
                raise ValueError(
                    f"cannot resume {out_dir}: config differs from the stored one {diff}"
                )
        config.save(cfg_path)

        if not has_lora(student):
            # LoRA's A matrices are initialised randomly: seed that from the config too.
            with torch.random.fork_rng():
                torch.manual_seed(_mix_seed(config.seed, 11) % (2**63 - 1))
                apply_joint_lora(student, rank=config.lora_rank, alpha=config.lora_alpha)
        params = [p for _, p in lora_parameters(student)]
        if not params:
            raise ValueError("the student has no LoRA parameters to train")
        for p in teacher.parameters():
            p.requires_grad_(False)
        teacher.eval()

        loss = OPDLoss(
            student,
            video_coeff=config.video_coeff,
            action_coeff=config.action_coeff,
            flow_coeff=config.flow_coeff,
            delta=config.delta,
            penalty=config.penalty,
            action_only=config.action_only,
        )
        optimizer = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
        self.config = config
        self.out_dir = out_dir
        self.student, self.teacher = student, teacher
        self.env_fn = env_fn
        self.screen_enabled = screen
        self.iteration = 0
        self.env_steps = 0  # control steps of collection (and calibration) roll-outs
        self.screen_env_steps = 0  # control steps of screening roll-outs
        self.history: list[dict] = []
        self.labeler = TeacherLabeler(
            teacher,
            mode=config.label_mode,
            noise_bank=LockedNoiseBank(config.task, "teacher"),
            batch_size=config.label_batch_size,
        )
        capacity = config.contexts * (config.rounds if config.aggregate else 1)
        buffer = self._make_buffer(capacity)
        self.calibration: TensorDictBase | None = None
        # what the last checkpoint stored (see save_checkpoint)
        self._buffer_parts: list[str] = []
        self._saved_len = 0
        self._calibration_part: str | None = None
        self._perm: torch.Tensor | None = None
        self._cursor = 0
        self._epoch = 0
        logger = logger if logger is not None else make_logger(config.logger, out_dir)
        stepper = OPDOptimizationStepper(
            params=params,
            grad_interaction_every=config.grad_interaction_every,
            clip_norm=config.grad_clip,
        )
        super().__init__(
            collector=_OPDSource(self),
            total_frames=config.iterations * config.contexts,
            frame_skip=1,
            optim_steps_per_batch=None,
            loss_module=loss,
            optimizer=optimizer,
            optimization_stepper=stepper,
            logger=logger,
            clip_grad_norm=config.grad_clip is not None,
            clip_norm=config.grad_clip,
            progress_bar=progress,
            num_epochs=1 if config.mode == "fixed_package" else config.epochs,
            log_interval=1,
            save_trainer_interval=10**12,
            auto_log_optim_steps=False,
        )
        self.stepper = stepper
        self.replay_buffer = buffer  # after Trainer.__init__, which resets the attribute
        self.register_op("batch_process", self._write_batch)
        self.register_op("pre_epoch", self._start_epoch)
        self.register_op("process_optim_batch", self._next_minibatch)
        self.register_op("post_steps", self._end_iteration)
        self._last_beta = 0.0
        self.stop_after = config.iterations
        self._t0 = time.time()
        if resume:
            self._resume()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_env(
        cls,
        env_fn: Callable[[], Any],
        student: WorldActionModel,
        teacher: WorldActionModel,
        config: OPDConfig | None = None,
        **kwargs,
    ) -> OPDTrainer:
        """Build a trainer from an env factory and the two models (TorchRL ``from_env`` style)."""
        return cls(student, teacher, env_fn, config=config, **kwargs)

    def _make_buffer(self, capacity: int) -> TensorDictReplayBuffer:
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(capacity), batch_size=self.config.batch_size
        )
        rb.append_transform(self.labeler, invert=True)  # label on write, stored once
        return rb

    # ------------------------------------------------------------------ collection
    def _policy(self, round_index: int, gen: torch.Generator):
        student = WAMPolicy(self.student, generator=gen, fresh_noise=True)
        c = self.config
        beta = (
            beta_at(
                c.beta_schedule, round_index, beta0=c.beta0, rounds=c.rounds, decay=c.beta_decay
            )
            if c.mode == "iterative"
            else 0.0
        )
        if beta <= 0.0:
            return student, 0.0
        teacher = WAMPolicy(self.teacher, generator=gen, fresh_noise=True)
        return BetaMixingPolicy(student, teacher, beta=beta, generator=gen), beta

    @torch.no_grad()
    def rollout_contexts(self, *, frames: int, seed: int, round_index: int = 0) -> TensorDictBase:
        """Collect ``frames`` student macro-steps with a TorchRL :class:`Collector`.

        Scene seeds and policy noise derive from ``seed``; returns the kept context
        entries (flat ``[frames]``), with ``"episode"`` ids and the executed flag.
        """
        gen = torch.Generator().manual_seed(_mix_seed(seed, 1))
        policy, beta = self._policy(round_index, gen)
        collector = Collector(
            self.env_fn,
            policy,
            frames_per_batch=frames,
            total_frames=frames,
            max_frames_per_traj=self.config.macro_steps_per_trajectory,
            auto_register_policy_transforms=False,
        )
        # The collector reset its env once at construction, with an unseeded scene:
        # seed the env, then reset again so every scene derives from ``seed``.
        collector.set_seed(_mix_seed(seed, 2) % (2**31 - 1))
        collector.reset()
        try:
            batch = next(iter(collector))
        finally:
            collector.shutdown()
        batch = batch.reshape(-1)
        if ("collector", "mask") in batch.keys(True):
            batch = batch[batch.get(("collector", "mask"))]
        keep = [k for k in _CONTEXT_KEYS if k in batch.keys(True)]
        out = batch.select(*keep).clone()
        traj = batch.get(("collector", "traj_ids"), None)
        if traj is not None:
            out.set("episode", traj.reshape(-1).long())
        out.set("success", batch.get(("next", "info", "success")).reshape(-1))
        # eps_a of the flow-matching term, stored with the context so training is replayable.
        c = self.student.config
        flow_gen = torch.Generator().manual_seed(_mix_seed(seed, 3))
        out.set(
            ("noise", "flow"), torch.randn(out.shape[0], c.chunk, c.action_dim, generator=flow_gen)
        )
        executed = batch.get(("mixing", "teacher_executed"), None)
        if executed is None:  # beta = 0: the student executed every chunk
            executed = torch.zeros(out.shape[0], dtype=torch.bool)
        out.set("teacher_executed", executed.reshape(-1))
        self._last_beta = beta
        self.env_steps += int(frames) * self._chunk
        return out

    @property
    def _chunk(self) -> int:
        return self.student.config.chunk

    def collect(self, iteration: int) -> TensorDictBase:
        """The student contexts of one package (fixed) or round (iterative)."""
        c = self.config
        if self.calibration is None and c.calibration_trajectories > 0:
            frames = c.calibration_trajectories * c.macro_steps_per_trajectory
            calib = self.rollout_contexts(frames=frames, seed=_mix_seed(c.seed, 10_000))
            self.calibration = self.labeler.label(calib)
        return self.rollout_contexts(
            frames=c.contexts, seed=_mix_seed(c.seed, iteration), round_index=iteration
        )

    # ------------------------------------------------------------------ hooks
    def _write_batch(self, batch: TensorDictBase) -> TensorDictBase:
        if batch.get_non_tensor("fresh"):
            if not self.config.aggregate:
                self.replay_buffer.empty()
                self._buffer_parts, self._saved_len = [], 0
            data = batch.exclude("fresh")
            n_traj = int(torch.unique(data["episode"]).numel()) if "episode" in data.keys() else -1
            self.replay_buffer.extend(data)  # TeacherLabeler labels on write
            self._log_scalars(
                {
                    "collect/contexts": data.shape[0],
                    "collect/trajectories": n_traj,
                    "collect/student_success_rate": float(data["success"].float().mean()),
                    "collect/beta": self._last_beta,
                    "collect/buffer_size": len(self.replay_buffer),
                }
            )
        return batch

    def _start_epoch(self, batch: TensorDictBase) -> TensorDictBase:
        n = len(self.replay_buffer)
        g = torch.Generator().manual_seed(
            _mix_seed(self.config.seed, 7, self.iteration, self._epoch)
        )
        self._perm = torch.randperm(n, generator=g)
        self._cursor = 0
        self._epoch += 1
        return batch

    def _next_minibatch(self, batch: TensorDictBase) -> TensorDictBase:
        if self._perm is None or self._cursor >= self._perm.numel():
            raise StopIteration
        idx = self._perm[self._cursor : self._cursor + self.config.batch_size]
        self._cursor += self.config.batch_size
        return self.replay_buffer.storage[idx]

    def _log_scalars(self, values: dict[str, float], step: int | None = None) -> None:
        step = self.stepper.steps if step is None else step
        if self.logger is not None:
            for k, v in values.items():
                self.logger.log_scalar(k, float(v), step=step)

    # ------------------------------------------------------------------ screening
    def calibration_terms(self) -> dict[str, float] | None:
        """Each ``loss_*`` term of the OPD loss on the calibration trajectories.

        Logged apart because the sum hides them: on PullCube-v1 the video term was 97 %
        of it and hid a 25 % drop of the action term.
        """
        if self.calibration is None:
            return None
        with torch.no_grad():
            out = self.loss_module(self.calibration.clone())
        return {k: float(v) for k, v in out.items() if k.startswith("loss_")}

    def calibration_loss(self) -> float | None:
        """The OPD loss on the disjoint calibration trajectories (no gradient)."""
        terms = self.calibration_terms()
        return None if terms is None else float(sum(terms.values()))

    def screen(self) -> dict[str, float | None]:
        """Screening-split success / progress of the current student, and calibration loss."""
        from torchrl_wamopd.evaluation import paired_evaluate

        c = self.config
        res = {"success": None, "progress": None}
        if self.screen_enabled and c.screening_seeds:
            result = paired_evaluate(
                {"student": WAMPolicy(self.student)},
                self.env_fn,
                seeds=list(c.screening_seeds),
                noise_banks=list(c.screening_banks),
                max_macro_steps=c.macro_steps_per_trajectory,
                task=c.task,
                progress_bar=False,
            )
            res["success"] = result.success_rate("student")
            steps = sum(int(m) for m in result.outcomes("student", "macro_steps"))
            self.screen_env_steps += steps * self._chunk
            prog = [p for p in result.outcomes("student", "progress") if p is not None]
            res["progress"] = float(sum(prog) / len(prog)) if prog else None
        terms = self.calibration_terms()
        res["calibration_loss"] = None if terms is None else float(sum(terms.values()))
        for k, v in (terms or {}).items():
            res[f"calibration_{k}"] = v
        return res

    @staticmethod
    def selection_key(entry: dict) -> tuple:
        """Predeclared order: higher success, then higher progress, then lower calibration loss."""

        def val(x, default):
            return default if x is None or (isinstance(x, float) and math.isnan(x)) else x

        return (
            val(entry.get("success"), -1.0),
            val(entry.get("progress"), -math.inf),
            -val(entry.get("calibration_loss"), math.inf),
        )

    # ------------------------------------------------------------------ checkpoints
    @property
    def checkpoint_dir(self) -> Path:
        return self.out_dir / "checkpoints"

    def _end_iteration(self) -> None:
        self.iteration += 1
        screen = self.screen()
        entry = {
            "iteration": self.iteration,
            "optim_steps": int(self.stepper.steps),
            "env_steps": int(self.env_steps),
            "screen_env_steps": int(self.screen_env_steps),
            "wall_s": round(time.time() - self._t0, 2),
            **screen,
        }
        self.history.append(entry)
        self._log_scalars(
            {f"screen/{k}": v for k, v in screen.items() if v is not None}
            | {"env_steps": self.env_steps, "wall_s": entry["wall_s"]}
        )
        self.save_checkpoint()
        self._write_selection()

    def _write_selection(self) -> None:
        """Copy the best checkpoint's adapters to ``selected/`` (each file replaced atomically)."""
        if not self.history:
            return
        best = max(self.history, key=self.selection_key)
        sel = self.out_dir / "selected"
        sel.mkdir(exist_ok=True)
        src = self.checkpoint_dir / f"iter_{best['iteration']:03d}" / "adapters.safetensors"
        if not src.is_file():
            warnings.warn(f"cannot select iteration {best['iteration']}: no {src}", stacklevel=2)
            return
        tmp = sel / ".adapters.safetensors.tmp"
        shutil.copyfile(src, tmp)
        os.replace(tmp, sel / "adapters.safetensors")
        atomic_write_json(sel / "selection.json", {"selected": best, "history": self.history})

    def save_checkpoint(self) -> Path:
        """Write adapters, optimiser, RNG state, buffer and counters for this iteration.

        The checkpoint is built in a temporary folder and renamed to
        ``checkpoints/iter_XXX`` (atomic), then ``checkpoints/latest.json`` is pointed
        at it: a crash at any point leaves the previous checkpoint whole and in use.
        """
        d = self.checkpoint_dir / f"iter_{self.iteration:03d}"
        with atomic_dir(d) as tmp:
            save_lora_adapters(self.student, tmp / "adapters.safetensors")
            torch.save(self.optimizer.state_dict(), tmp / "optimizer.pt")
            torch.save({"torch": torch.get_rng_state()}, tmp / "rng.pt")
            # Buffer and calibration set as memory-mapped TensorDicts (JSON + raw arrays, no
            # pickle), never a shared folder rewritten in place: each checkpoint stores the
            # contexts added since the previous one and lists the parts that make its buffer.
            n = len(self.replay_buffer)
            parts = list(self._buffer_parts)
            if n > self._saved_len:
                self.replay_buffer.storage[self._saved_len : n].memmap(tmp / "buffer")
                parts.append(f"{d.name}/buffer")
            calibration = self._calibration_part
            if self.calibration is not None and calibration is None:
                self.calibration.memmap(tmp / "calibration")
                calibration = f"{d.name}/calibration"
            state = {
                "iteration": self.iteration,
                "optim_steps": int(self.stepper.steps),
                "collected_frames": int(self.collected_frames),
                "env_steps": int(self.env_steps),
                "screen_env_steps": int(self.screen_env_steps),
                "epoch_counter": self._epoch,
                "stepper": self.stepper.state_dict(),
                "history": self.history,
                "buffer_size": n,
                "buffer_parts": parts,
                "calibration": calibration,
                "config": self.config.to_dict(),
            }
            atomic_write_json(tmp / "state.json", state)
        atomic_write_json(
            self.checkpoint_dir / _POINTER, {"iteration": self.iteration, "path": d.name}
        )
        self._buffer_parts, self._saved_len, self._calibration_part = parts, n, calibration
        return d

    def _checkpoint_candidates(self) -> list[Path]:
        """Checkpoint folders to try, newest first: the pointer's, then every complete one."""
        root = self.checkpoint_dir
        done = sorted(
            (p for p in root.glob("iter_*") if (p / "state.json").is_file()), reverse=True
        )
        pointer = root / _POINTER
        if pointer.exists():
            try:
                target = root / str(read_json(pointer, what="checkpoint pointer")["path"])
            except (ValueError, KeyError, TypeError) as err:
                warnings.warn(
                    f"{pointer} is unreadable ({err}); using the newest complete checkpoint",
                    stacklevel=3,
                )
            else:
                done = [target] + [p for p in done if p != target]
        return done

    def _read_checkpoint(self, d: Path) -> tuple[dict, TensorDictBase, TensorDictBase | None]:
        """State, buffer and calibration set of checkpoint ``d``, checked against this run.

        Nothing of the trainer changes here; errors name the file.
        """
        path = d / "state.json"
        state = read_json(path, what="checkpoint state")
        if not isinstance(state, dict):
            raise ValueError(f"checkpoint state {path} must hold a JSON object")
        missing = [k for k in _STATE_KEYS if k not in state]
        if missing:
            raise ValueError(f"checkpoint state {path} lacks {missing}")
        stored = state.get("config")
        if stored is not None and stored != self.config.to_dict():
            raise ValueError(f"checkpoint {d} was written by another config")
        for f in ("adapters.safetensors", "optimizer.pt", "rng.pt"):
            if not (d / f).is_file():
                raise ValueError(f"checkpoint {d} lacks {f}")
        parts = state.get("buffer_parts")
        if parts is None:  # checkpoints of version <= 0.1.0 kept one shared buffer folder
            folders = [d / "buffer" if (d / "buffer").exists() else self.out_dir / "buffer"]
            cal = d / "calibration"
        else:
            folders = [self._part(p, path) for p in parts]
            cal = state.get("calibration")
            cal = None if cal is None else self._part(cal, path)
        try:
            loaded = [TensorDict.load_memmap(f) for f in folders]
            data = torch.cat(loaded).clone() if loaded else None
            calibration = None
            if cal is not None and cal.exists():
                calibration = TensorDict.load_memmap(cal).clone()
            elif parts is not None and cal is not None:
                raise FileNotFoundError(f"no calibration set {cal}")
        except Exception as err:  # tensordict raises several types for a broken folder
            raise ValueError(f"checkpoint {d}: cannot read its buffer {folders}: {err}") from err
        got = 0 if data is None else data.shape[0]
        size = state.get("buffer_size", got)
        if got != size:
            raise ValueError(f"checkpoint {d}: its buffer holds {got} contexts, {path} says {size}")
        return state, data, calibration

    def _part(self, name: str, path: Path) -> Path:
        """A buffer part named in a ``state.json``: ``iter_XXX/buffer`` inside ``checkpoints/``."""
        parts = Path(str(name)).parts
        if len(parts) != 2 or not parts[0].startswith("iter_") or ".." in parts:
            raise ValueError(f"checkpoint state {path} names a bad buffer part {name!r}")
        return self.checkpoint_dir / name

    def _resume(self) -> None:
        # folders of a checkpoint that was being written when the last run was killed
        for tmp in self.checkpoint_dir.glob(".iter_*"):
            shutil.rmtree(tmp, ignore_errors=True)
        errors = []
        for d in self._checkpoint_candidates():
            try:
                state, data, calibration = self._read_checkpoint(d)
            except (FileNotFoundError, ValueError) as err:
                errors.append(str(err))
                continue
            if errors:
                warnings.warn(
                    f"skipped unusable checkpoint(s): {errors}; resuming from {d}", stacklevel=3
                )
            self._load_checkpoint(d, state, data, calibration)
            return
        if errors:
            warnings.warn(
                f"no usable checkpoint in {self.checkpoint_dir} ({errors}); starting afresh",
                stacklevel=3,
            )

    def _load_checkpoint(self, d: Path, state: dict, data, calibration) -> None:
        load_lora_adapters(self.student, d / "adapters.safetensors")
        self.optimizer.load_state_dict(torch.load(d / "optimizer.pt", weights_only=True))
        torch.set_rng_state(torch.load(d / "rng.pt", weights_only=True)["torch"])
        # Stored contexts carry their labels: the labeller passes them through unchanged.
        if data is not None:
            self.replay_buffer.extend(data)
        self.calibration = calibration
        legacy = "buffer_parts" not in state  # the next checkpoint then stores everything
        self._buffer_parts = [] if legacy else list(state["buffer_parts"])
        self._saved_len = 0 if legacy else int(state["buffer_size"])
        self._calibration_part = None if legacy else state.get("calibration")
        self.iteration = state["iteration"]
        self._optim_count = state["optim_steps"]
        self.collected_frames = state["collected_frames"]
        self.env_steps = state["env_steps"]
        self.screen_env_steps = int(state.get("screen_env_steps", 0))
        self._epoch = state["epoch_counter"]
        self.stepper.load_state_dict(state["stepper"])
        self.history = state["history"]
        # a crash between the checkpoint and the selection left selected/ one step behind
        self._write_selection()

    # ------------------------------------------------------------------ run
    def train(self, *, max_iterations: int | None = None) -> dict:
        """Run the remaining iterations (at most ``max_iterations`` more); returns the selection.

        Stopping early leaves a complete checkpoint behind: a later ``resume=True``
        trainer continues exactly where this one stopped.
        """
        todo = self.config.iterations - self.iteration
        if max_iterations is not None:
            todo = min(todo, int(max_iterations))
        self.stop_after = self.iteration + todo
        if todo > 0:
            super().train()
        sel = self.out_dir / "selected" / "selection.json"
        if sel.exists():
            return read_json(sel, what="checkpoint selection")
        return {"history": self.history}
