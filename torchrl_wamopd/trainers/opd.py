"""OPDTrainer: WAM-OPD as a TorchRL algorithm on ``torchrl.trainers.Trainer`` and its hooks.

One outer trainer iteration is one *epoch* over a fixed package (``mode="fixed_package"``,
the paper's recipe) or one *round* of fresh student collection, teacher labelling and
bounded updates (``mode="iterative"``, the paper's stated next step). With
``config.context_source`` ``"teacher"`` or ``"demos"`` the same trainer is off-policy
distillation: the contexts come from the teacher's roll-outs or from motion-planner
demonstrations instead of the student's. Hooks:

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

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.trainers import Trainer

from torchrl_wamopd.modules import (
    LockedNoiseBank,
    WAMPolicy,
    WorldActionModel,
    apply_joint_lora,
    has_lora,
    lora_parameters,
)
from torchrl_wamopd.objectives import OPDLoss
from torchrl_wamopd.trainers.config import OPDConfig, beta_at, extends_rounds
from torchrl_wamopd.trainers.mixing import BetaMixingPolicy
from torchrl_wamopd.trainers.opd_checkpoint import CheckpointMixin
from torchrl_wamopd.trainers.opd_demos import student_solved
from torchrl_wamopd.trainers.opd_ema import AdapterEMA
from torchrl_wamopd.trainers.opd_screening import ScreeningMixin
from torchrl_wamopd.trainers.opd_source import CONTEXT_KEYS, OPDSource, record_extension
from torchrl_wamopd.trainers.opd_stepper import OPDOptimizationStepper, make_logger, mix_seed
from torchrl_wamopd.transforms.teacher_labeler import TeacherLabeler
from torchrl_wamopd.utils.io import read_json

__all__ = ["OPDOptimizationStepper", "OPDTrainer", "make_logger"]


class OPDTrainer(CheckpointMixin, ScreeningMixin, Trainer):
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
    previous run was killed. Before the first update and after every iteration the
    student is rolled out on the screening split; its success and its on-policy
    disagreement with the teacher are logged (``before/*``, ``screen/*``) and the
    checkpoint chosen by the predeclared ``config.selection`` rule is copied to
    ``selected/adapters.safetensors`` (see :mod:`~torchrl_wamopd.trainers.opd_screening`).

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
        resume: continue from the last checkpoint in ``out_dir``. The config must be
            the stored one, or the stored one with more ``rounds`` (iterative mode, a
            beta schedule other than ``linear``): that extends a finished run exactly
            as a fresh run with those rounds would have gone on, and is logged in
            ``out_dir/extensions.json``.
        progress: tqdm progress bars.
        logger: a TorchRL logger (default: ``make_logger(config.logger, out_dir)``).
        screen: run the screening evaluation each iteration (disable for speed).
        demo_source: with ``config.context_source="demos"``, the callable
            ``(contexts, seed=...) -> (contexts TensorDict, env steps)`` that produces
            demonstration contexts (:class:`~torchrl_wamopd.trainers.opd_demos.
            DemoContextSource`); unused otherwise.

    Raises:
        ValueError: ``config.act_noise_scale`` is ``None`` (resolve it from the release
            card first: :meth:`OPDConfig.resolved`), or ``context_source="demos"``
            without a ``demo_source``.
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
        demo_source: Callable[..., tuple[TensorDictBase, int]] | None = None,
    ):
        config = config if config is not None else OPDConfig()
        if not isinstance(config, OPDConfig):
            raise TypeError(f"OPDTrainer config must be an OPDConfig, got {type(config).__name__}")
        if config.act_noise_scale is None:  # the card's student temperature, unresolved
            raise ValueError("OPDTrainer config.act_noise_scale is None: resolve it first, "
                             "config.resolved(release.noise_scale('student'))")  # fmt: skip
        if config.context_source == "demos" and not callable(demo_source):
            raise ValueError("OPDTrainer config.context_source='demos' needs a demo_source "
                             f"(DemoContextSource.from_release(release)), got {demo_source!r}")  # fmt: skip
        self.demo_source = demo_source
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
                if not extends_rounds(stored, config):
                    now = config.to_dict()
                    diff = {k: (v, now[k]) for k, v in stored.to_dict().items() if now[k] != v}
                    raise ValueError(
                        f"cannot resume {out_dir}: config differs from the stored one {diff}"
                        " (only more rounds of an iterative run whose beta schedule does not"
                        " depend on the round count may be added)"
                    )
                record_extension(out_dir, stored.rounds, config.rounds)
        config.save(cfg_path)

        if not has_lora(student):
            # LoRA's A matrices are initialised randomly: seed that from the config too.
            with torch.random.fork_rng():
                torch.manual_seed(mix_seed(config.seed, 11) % (2**63 - 1))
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
        shared = config.label_noise == "shared"
        self.labeler = TeacherLabeler(
            teacher,
            mode=config.label_mode,
            noise=config.label_noise,
            noise_bank=None if shared else LockedNoiseBank(config.task, "teacher"),
            noise_scale=config.label_noise_scale,
            batch_size=config.label_batch_size,
        )
        capacity = config.contexts * config.label_draws * (config.rounds if config.aggregate else 1)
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
        #: the adapters' moving average, the policy when ``config.ema_decay > 0``
        self.ema = (
            AdapterEMA(lora_parameters(student), decay=config.ema_decay)
            if config.ema_decay > 0
            else None
        )
        stepper = OPDOptimizationStepper(
            params=params,
            grad_interaction_every=config.grad_interaction_every,
            clip_norm=config.grad_clip,
            ema=self.ema,
        )
        super().__init__(
            collector=OPDSource(self),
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
    def _policy(self, round_index: int, gen: torch.Generator, *, teacher_acts: bool = False):
        c = self.config
        student = WAMPolicy(
            self.student, generator=gen, fresh_noise=True, noise_scale=c.act_noise_scale
        )
        beta = (
            1.0
            if teacher_acts
            # off-policy: the teacher executes every chunk
            else (
                beta_at(
                    c.beta_schedule, round_index, beta0=c.beta0, rounds=c.rounds, decay=c.beta_decay
                )
                if c.mode == "iterative"
                else 0.0
            )
        )
        if beta <= 0.0:
            return student, 0.0
        teacher = WAMPolicy(self.teacher, generator=gen, fresh_noise=True)
        return BetaMixingPolicy(student, teacher, beta=beta, generator=gen), beta

    @torch.no_grad()
    def rollout_contexts(
        self, *, frames: int, seed: int, round_index: int = 0, teacher_acts: bool = False
    ) -> TensorDictBase:
        """Collect ``frames`` student macro-steps with a TorchRL :class:`Collector`.

        Scene seeds and policy noise derive from ``seed``; returns the kept context
        entries (flat ``[frames]``), with ``"episode"`` ids and the executed flag.
        ``teacher_acts``: the teacher executes every chunk (off-policy distillation on
        its roll-outs); the stored plan, chunk and noise stay the student's, solved for
        the histories the teacher visited.
        """
        gen = torch.Generator().manual_seed(mix_seed(seed, 1))
        policy, beta = self._policy(round_index, gen, teacher_acts=teacher_acts)
        if self.config.collector_backend == "ray":
            from torchrl.collectors.distributed import RayCollector

            from torchrl_wamopd.utils.ray_utils import init_ray

            # the running cluster, or a local one, left up for the next rounds
            init_ray()
            collector = RayCollector(
                [self.env_fn],
                policy,
                frames_per_batch=frames,
                total_frames=frames,
                max_frames_per_traj=self.config.macro_steps_per_trajectory,
                num_collectors=1,
                sync=True,
                collector_kwargs={"auto_register_policy_transforms": False},
                remote_configs={"num_cpus": 1},
            )
            collector.update_policy_weights_(policy)  # the student's weights as they are now
            reset = lambda: collector.map_fn("reset")  # noqa: E731
        else:
            collector = Collector(
                self.env_fn,
                policy,
                frames_per_batch=frames,
                total_frames=frames,
                max_frames_per_traj=self.config.macro_steps_per_trajectory,
                auto_register_policy_transforms=False,
            )
            reset = collector.reset
        # The collector reset its env once at construction, with an unseeded scene:
        # seed the env, then reset again so every scene derives from ``seed``.
        collector.set_seed(mix_seed(seed, 2) % (2**31 - 1))
        reset()
        try:
            batch = next(iter(collector))
        finally:
            collector.shutdown()
        batch = batch.reshape(-1)
        if ("collector", "mask") in batch.keys(True):
            batch = batch[batch.get(("collector", "mask"))]
        return self._contexts(batch, episode=batch.get(("collector", "traj_ids"), None),
                              success=batch.get(("next", "info", "success")),
                              executed=batch.get(("mixing", "teacher_executed"), None),
                              seed=seed, beta=beta, env_steps=int(frames) * self._chunk)  # fmt: skip

    def _contexts(self, td, *, episode, success, executed, seed, beta, env_steps):
        """``td``'s kept entries with episodes, success, flow noise and the executed flag
        (``None``: the student's); counts the env steps and records ``beta``."""
        keep = [k for k in CONTEXT_KEYS if k in td.keys(True)]
        out = td.select(*keep).clone()
        if episode is not None:
            out.set("episode", episode.reshape(-1).long())
        out.set("success", success.reshape(-1))
        flow_gen = torch.Generator().manual_seed(mix_seed(seed, 3))
        out.set(("noise", "flow"), self._flow_noise(out.shape[0], flow_gen))
        if executed is None:
            executed = torch.zeros(out.shape[0], dtype=torch.bool)
        out.set("teacher_executed", executed.reshape(-1))
        self._last_beta = beta
        self.env_steps += int(env_steps)
        return out

    @property
    def _chunk(self) -> int:
        return self.student.config.chunk

    def _flow_noise(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``eps_a`` of the flow-matching term for ``n`` contexts, stored with them so
        training is replayable."""
        c = self.student.config
        return torch.randn(n, c.chunk, c.action_dim, generator=generator)

    @torch.no_grad()
    def demo_contexts(self, *, frames: int, seed: int) -> TensorDictBase:
        """``frames`` contexts from ``demo_source`` as :meth:`rollout_contexts` gives them
        (:func:`~torchrl_wamopd.trainers.opd_demos.student_solved`); the source's env
        steps count like a roll-out's."""
        ctx, steps = self.demo_source(int(frames), seed=mix_seed(seed, 4) % (2**63 - 1))
        solved = student_solved(self.student, ctx, noise_scale=self.config.act_noise_scale,
                                seed=mix_seed(seed, 1))  # fmt: skip
        return self._contexts(solved, episode=ctx["episode"], success=ctx["success"],
                              executed=None, seed=seed, beta=0.0, env_steps=steps)  # fmt: skip

    def collect(self, iteration: int) -> TensorDictBase:
        """One package's (round's) contexts from ``config.context_source``: the student's
        roll-outs, the teacher's, or demos. Calibration contexts are always the student's."""
        c = self.config
        if self.calibration is None and c.calibration_trajectories > 0:
            frames = c.calibration_trajectories * c.macro_steps_per_trajectory
            calib = self.rollout_contexts(frames=frames, seed=mix_seed(c.seed, 10_000))
            self.calibration = self.labeler.label(calib)
        seed = mix_seed(c.seed, iteration)
        if c.context_source == "demos":
            return self.demo_contexts(frames=c.contexts, seed=seed)
        return self.rollout_contexts(frames=c.contexts, seed=seed, round_index=iteration,
                                     teacher_acts=c.context_source == "teacher")  # fmt: skip

    @torch.no_grad()
    def with_noise_draws(self, data: TensorDictBase) -> TensorDictBase:
        """``data`` followed by ``label_draws - 1`` copies of it with fresh student noise.

        Each copy draws new video, action and flow noise (seeded by ``(seed, iteration)``)
        and the student re-solves its ``"video_plan"`` / ``"action_chunk"`` from it: what
        it would have executed there with that noise, which the shared-noise labeller
        then solves the teacher from. All else is the collected context's.
        """
        k = self.config.label_draws
        if k == 1:
            return data
        gen = torch.Generator().manual_seed(mix_seed(self.config.seed, 11, self.iteration))
        policy = WAMPolicy(self.student, generator=gen, fresh_noise=True,
                           noise_scale=self.config.act_noise_scale)  # fmt: skip
        keys = list(data.keys(True, True))
        copies = [data]
        for _ in range(k - 1):
            copy = policy(data.clone()).select(*keys)
            copies.append(copy.set(("noise", "flow"), self._flow_noise(copy.shape[0], gen)))
        return torch.cat(copies)

    # ------------------------------------------------------------------ hooks
    def _write_batch(self, batch: TensorDictBase) -> TensorDictBase:
        if batch.get_non_tensor("fresh"):
            if not self.config.aggregate:
                self.replay_buffer.empty()
                self._buffer_parts, self._saved_len = [], 0
            data = batch.exclude("fresh")
            n_traj = int(torch.unique(data["episode"]).numel()) if "episode" in data.keys() else -1
            stored = self.with_noise_draws(data)
            self.replay_buffer.extend(stored)  # TeacherLabeler labels on write
            self._log_scalars(
                {
                    "collect/contexts": data.shape[0],
                    "collect/labelled_contexts": stored.shape[0],
                    "collect/trajectories": n_traj,
                    "collect/student_success_rate": float(data["success"].float().mean()),
                    "collect/beta": self._last_beta,
                    "collect/buffer_size": len(self.replay_buffer),
                }
            )
        return batch

    def _start_epoch(self, batch: TensorDictBase) -> TensorDictBase:
        if self.ema is not None:  # the optimiser steps the raw adapters, not the average
            self.ema.restore()
        n = len(self.replay_buffer)
        g = torch.Generator().manual_seed(
            mix_seed(self.config.seed, 7, self.iteration, self._epoch)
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
            self._screen_baseline()
            super().train()
        sel = self.out_dir / "selected" / "selection.json"
        if sel.exists():
            return read_json(sel, what="checkpoint selection")
        return {"history": self.history}
