"""OPDTrainer: WAM-OPD as a TorchRL algorithm, with TorchRL ``Trainer`` hook stages.

One outer trainer iteration is one *epoch* over a fixed package (``mode="fixed_package"``,
the paper's recipe) or one *round* of fresh student collection, teacher labelling and
bounded updates (``mode="iterative"``, the paper's stated next step). With
``config.collect.context_source`` ``"teacher"`` or ``"demos"`` the same trainer is off-policy
distillation: the contexts come from the teacher's roll-outs or from motion-planner
demonstrations instead of the student's.

The trainer owns its collaborators: a :class:`~torchrl_wamopd.trainers.opd_source.
ContextSource` (contexts from TorchRL collectors built from the student as it is now), a
replay buffer whose :class:`~torchrl_wamopd.transforms.TeacherLabeler` labels on write,
:class:`OPDOptimizationStepper` (one AdamW step on the LoRA parameters), the screener and
checkpoint selector of :mod:`~torchrl_wamopd.trainers.opd_screening` and an
:class:`~torchrl_wamopd.trainers.opd_checkpoint.OPDCheckpointer` (atomic, resumable).

Its own steps are ``torchrl.trainers.Trainer`` hooks (:class:`~torchrl_wamopd.trainers.
hooks.TrainerHooks`), registered first, so yours at a stage run after them:
``batch_process`` (:meth:`OPDTrainer.write_batch`), ``pre_epoch``
(:meth:`OPDTrainer.start_epoch`: a permutation drawn from ``(seed, iteration, epoch)``,
reproducible and resumable), ``process_optim_batch`` (:meth:`OPDTrainer.next_minibatch`)
and ``post_steps`` (:meth:`OPDTrainer.end_iteration`: screening, checkpoint, selection).
Under ``torchrun`` the updates are data-parallel (:mod:`~torchrl_wamopd.trainers.opd_distributed`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_wamopd.modules import (
    LockedNoiseBank,
    WorldActionModel,
    apply_joint_lora,
    has_lora,
    lora_parameters,
    save_lora_adapters,
)
from torchrl_wamopd.objectives import OPDLoss
from torchrl_wamopd.trainers.config import OPDConfig
from torchrl_wamopd.trainers.hooks import TrainerHooks
from torchrl_wamopd.trainers.opd_checkpoint import OPDCheckpointer, store_config
from torchrl_wamopd.trainers.opd_distributed import OPDDistributed
from torchrl_wamopd.trainers.opd_ema import AdapterEMA
from torchrl_wamopd.trainers.opd_screening import CheckpointSelector, Screener
from torchrl_wamopd.trainers.opd_source import ContextSource, check_opd_inputs
from torchrl_wamopd.trainers.opd_stepper import OPDOptimizationStepper, make_logger, mix_seed
from torchrl_wamopd.transforms.teacher_pool import teacher_labeler
from torchrl_wamopd.utils.io import read_json

__all__ = ["OPDOptimizationStepper", "OPDTrainer", "make_logger"]


class OPDTrainer:
    """On-policy distillation of a one-step WAM student from a frozen many-step teacher.

    The student acts (its deployment graph; optionally DAgger beta-mixed with the
    teacher in iterative mode), the :class:`~torchrl_wamopd.transforms.TeacherLabeler`
    labels exactly the histories it visited when they are written into a TorchRL
    replay buffer, and rank-``r`` JointLoRA adapters on the shared blocks are trained
    with :class:`~torchrl_wamopd.objectives.OPDLoss` (paper eq. objective).

    A checkpoint is written after each epoch (fixed package) or round (iterative), see
    :class:`~torchrl_wamopd.trainers.opd_checkpoint.OPDCheckpointer`; ``resume=True``
    continues from the last complete one and ends with the same adapters as an
    uninterrupted run, wherever the previous run was killed. Before the first update and after every iteration the
    student is rolled out on the screening split; its success and its on-policy
    disagreement with the teacher are logged (``before/*``, ``screen/*``) and the
    checkpoint chosen by the predeclared ``config.screening.selection`` rule is copied to
    ``selected/adapters.safetensors`` (see :mod:`~torchrl_wamopd.trainers.opd_screening`).

    Hooks are registered as on a TorchRL ``Trainer``: :meth:`register_op` with one of
    its stage names (``"post_optim_log"``, ``"post_steps"``, ...); a mapping returned by
    a ``*_log`` hook is logged at the current optimiser step. The trainer is not a
    ``torchrl.trainers.Trainer``: its data come from a :class:`ContextSource`, not a
    collector, and it checkpoints itself (TorchRL's trainer saving is not used).

    Launched by ``torchrun --nproc-per-node N`` it trains data-parallel: rank 0 collects,
    labels, screens and checkpoints, every rank steps DDP on its shard of each minibatch
    and resumes from rank 0's checkpoints (:mod:`~torchrl_wamopd.trainers.opd_distributed`).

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
        resume: continue from the last checkpoint in ``out_dir``, under the stored config
            or one :func:`~torchrl_wamopd.trainers.resumable` accepts (more ``rounds`` of an
            iterative run, whose schedule ignores the count, go on exactly as a fresh run
            would; another collector backend), logged in ``out_dir/extensions.json``.
        progress: a tqdm progress bar over the iterations.
        logger: a TorchRL logger (default: ``make_logger(config.run.logger, out_dir)``).
        screen: run the screening evaluation each iteration (disable for speed).
        demo_source: with ``config.collect.context_source="demos"``, the callable
            ``(contexts, seed=...) -> (contexts TensorDict, env steps)`` that produces
            demonstration contexts (:class:`~torchrl_wamopd.trainers.opd_demos.
            DemoContextSource`); unused otherwise.

    Raises:
        ValueError: ``config.collect.act_noise_scale`` is ``None`` (resolve it from the release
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
        check_opd_inputs(student, teacher, env_fn, config=config, demo_source=demo_source)
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        self.dist = OPDDistributed.from_env(next(student.parameters()).device)  # torchrun: DDP
        resume = resume or self.dist.restart_count > 0  # a torchrun restart resumes
        self.dist.on_main(store_config, out_dir, config, resume=resume)

        if not has_lora(student):
            # LoRA's A matrices are initialised randomly: seed that from the config too.
            with torch.random.fork_rng():
                torch.manual_seed(mix_seed(config.seed, 11) % (2**63 - 1))
                apply_joint_lora(student, rank=config.lora.lora_rank, alpha=config.lora.lora_alpha)
        params = [p for _, p in lora_parameters(student)]
        if not params:
            raise ValueError("the student has no LoRA parameters to train")
        for p in teacher.parameters():
            p.requires_grad_(False)
        teacher.eval()

        self.config = config
        self.out_dir = out_dir
        self.student, self.teacher = student, teacher
        self.env_fn, self.demo_source = env_fn, demo_source
        self.loss_module = OPDLoss(
            student,
            video_coeff=config.loss.video_coeff,
            action_coeff=config.loss.action_coeff,
            flow_coeff=config.loss.flow_coeff,
            delta=config.loss.delta,
            penalty=config.loss.penalty,
            action_only=config.loss.action_only,
        )
        self.optimizer = torch.optim.AdamW(
            params, lr=config.optim.lr, weight_decay=config.optim.weight_decay
        )
        if logger is None:  # rank 0 logs
            logger = self.dist.on_main(make_logger, config.run.logger, out_dir)
        self.logger = logger
        self.progress = progress
        #: epochs of updates per outer iteration (a fixed package's iteration is one epoch)
        self.num_epochs = 1 if config.mode == "fixed_package" else config.epochs
        shared = config.label.label_noise == "shared"
        self.labeler = teacher_labeler(
            teacher,
            workers=config.label.label_workers,
            mode=config.label.label_mode,
            noise=config.label.label_noise,
            noise_bank=None if shared else LockedNoiseBank(config.task, "teacher"),
            noise_scale=config.label.label_noise_scale,
            batch_size=config.label.label_batch_size,
        )
        capacity = (config.contexts * config.label.label_draws
                    * (config.rounds if config.collect.aggregate else 1))  # fmt: skip
        self.replay_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(capacity), batch_size=config.optim.batch_size
        )
        self.replay_buffer.append_transform(self.labeler, invert=True)  # label on write, once
        #: the adapters' moving average, the policy when ``config.optim.ema_decay > 0``
        self.ema = (AdapterEMA(lora_parameters(student), decay=config.optim.ema_decay)
                    if config.optim.ema_decay > 0 else None)  # fmt: skip
        self.stepper = self.dist.stepper(
            params=params,
            grad_interaction_every=config.run.grad_interaction_every,
            clip_norm=config.optim.grad_clip,
            ema=self.ema,
            log_scalars=self.log_scalars,
        )
        self.source = ContextSource(student, teacher, env_fn, config=config,
                                    demo_source=demo_source)  # fmt: skip
        self.screener = Screener(student, teacher, env_fn, config=config,
                                 loss_module=self.loss_module, enabled=screen)  # fmt: skip
        self.checkpointer = OPDCheckpointer(
            out_dir / "checkpoints",
            config=config,
            student=student,
            optimizer=self.optimizer,
            replay_buffer=self.replay_buffer,
            ema=self.ema,
        )
        self.selector = CheckpointSelector(
            out_dir, config=config, adapters_path=self.checkpointer.adapters_path
        )

        self.iteration = 0
        self.collected_frames = 0  # contexts handed to the loop (one package per epoch)
        self.history: list[dict] = []
        #: the labelled calibration contexts (student roll-outs), collected once
        self.calibration: TensorDictBase | None = None
        self.stop_after = config.iterations
        self._perm: torch.Tensor | None = None
        self._cursor = 0
        self._epoch = 0
        self._t0 = time.time()
        self.hooks = TrainerHooks(log=self._log_hook_values)
        self.register_op("batch_process", self.write_batch)
        self.register_op("pre_epoch", self.start_epoch)
        self.register_op("process_optim_batch", self.next_minibatch)
        self.register_op("post_steps", self.end_iteration)
        self.register_op("shutdown", self.labeler.close)  # a labelling pool stops its actors
        if resume:
            self._restore()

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

    # ------------------------------------------------------------------ hooks
    def register_op(self, dest: str, op: Callable, **kwargs) -> None:
        """Call ``op`` at stage ``dest`` of the loop, as ``torchrl.trainers.Trainer.register_op``.

        The stages are :data:`~torchrl_wamopd.trainers.hooks.HOOK_STAGES`; hooks of a
        stage run in the order they were registered, after the trainer's own.
        """
        self.hooks.register(dest, op, **kwargs)

    register_hook = register_op

    def register_module(self, module_name: str, module: Any) -> None:
        """Keep a hook object by name (for TorchRL ``TrainerHookBase.register``)."""
        self.hooks.register_module(module_name, module)

    # ------------------------------------------------------------------ collection
    @property
    def env_steps(self) -> int:
        """Control steps of the collection (and calibration) roll-outs so far."""
        return self.source.env_steps

    @property
    def screen_env_steps(self) -> int:
        """Control steps of the screening roll-outs so far."""
        return self.screener.env_steps

    def rollout_contexts(self, *, frames: int, seed: int, round_index: int = 0,
                         teacher_acts: bool = False) -> TensorDictBase:  # fmt: skip
        """:meth:`ContextSource.rollout_contexts` of the trainer's source."""
        return self.source.rollout_contexts(frames=frames, seed=seed, round_index=round_index,
                                            teacher_acts=teacher_acts)  # fmt: skip

    def demo_contexts(self, *, frames: int, seed: int) -> TensorDictBase:
        """:meth:`ContextSource.demo_contexts` of the trainer's source."""
        return self.source.demo_contexts(frames=frames, seed=seed)

    def collect(self, iteration: int) -> TensorDictBase:
        """One package's (round's) contexts from ``config.collect.context_source``: the student's
        roll-outs, the teacher's, or demos. The calibration contexts (always the
        student's) are collected and labelled first, once."""
        if self.calibration is None and self.config.screening.calibration_trajectories > 0:
            self.calibration = self.labeler.label(self.source.calibration_contexts())
        return self.source.contexts(iteration)

    def with_noise_draws(self, data: TensorDictBase) -> TensorDictBase:
        """:meth:`ContextSource.with_noise_draws` at the current iteration."""
        return self.source.with_noise_draws(data, self.iteration)

    def _next_batch(self) -> TensorDictBase:
        """The loop's item of this iteration: fresh contexts (``batch["fresh"]``), or an
        empty marker for a later epoch of a fixed package (the data is in the buffer)."""
        fresh = self.config.mode == "iterative" or len(self.replay_buffer) == 0
        batch = self.dist.on_main(self.collect, self.iteration) if fresh else None
        if batch is None:  # a later epoch of a package, or a rank that does not collect
            batch = TensorDict({}, batch_size=[self.config.contexts])
        batch.set_non_tensor("fresh", fresh)
        return batch

    # ------------------------------------------------------------------ the trainer's hooks
    def write_batch(self, batch: TensorDictBase) -> TensorDictBase:
        """``batch_process``: fresh contexts (and their noise draws) into the buffer."""
        if batch.get_non_tensor("fresh"):
            if not self.config.collect.aggregate:
                self.replay_buffer.empty()
                self.checkpointer.buffer_emptied()
            data = batch.exclude("fresh")
            n_traj = int(torch.unique(data["episode"]).numel()) if "episode" in data.keys() else -1
            # rank 0 labels, every rank stores (the labeller passes labelled contexts through)
            stored = self.dist.from_main(lambda: self.labeler.label(self.with_noise_draws(data)))
            self.replay_buffer.extend(stored)
            if self.dist.is_main:  # the collected contexts are rank 0's
                success = float(data["success"].float().mean())
                self.log_scalars({"collect/contexts": data.shape[0],
                                  "collect/labelled_contexts": stored.shape[0],
                                  "collect/trajectories": n_traj,
                                  "collect/student_success_rate": success,
                                  "collect/beta": self.source.last_beta,
                                  "collect/buffer_size": len(self.replay_buffer)})  # fmt: skip
        return batch

    def start_epoch(self, batch: TensorDictBase) -> TensorDictBase:
        """``pre_epoch``: this epoch's permutation of the buffer."""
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

    def next_minibatch(self, batch: TensorDictBase) -> TensorDictBase:
        """``process_optim_batch``: the permutation's next minibatch; ``StopIteration`` at its end."""
        if self._perm is None or self._cursor >= self._perm.numel():
            raise StopIteration
        idx = self._perm[self._cursor : self._cursor + self.config.optim.batch_size]
        self._cursor += self.config.optim.batch_size
        return self.replay_buffer.storage[idx]

    def end_iteration(self) -> None:
        """``post_steps``: screen, log, checkpoint and select after an iteration."""
        if self.ema is not None:  # the average is the policy: screened, saved, next to act
            self.ema.to_model()
        self.iteration += 1
        if not self.dist.is_main:  # rank 0 screens, logs, checkpoints and selects
            return
        screen = self._screen_entry(round(time.time() - self._t0, 2))
        self.log_scalars(
            {f"screen/{k}": v for k, v in screen.items() if v is not None}
            | {"env_steps": self.env_steps, "wall_s": self.history[-1]["wall_s"]}
        )
        self.save_checkpoint()
        self.write_selection()

    def log_scalars(self, values: dict[str, float], step: int | None = None) -> None:
        """Log ``values`` to the logger at ``step`` (default: the optimiser step)."""
        step = self.stepper.steps if step is None else step
        if self.logger is not None:
            for k, v in values.items():
                self.logger.log_scalar(k, float(v), step=step)

    # ------------------------------------------------------------------ screening, selection
    @property
    def selection_rule(self):
        """The rule of ``selection="disagreement"`` (:attr:`CheckpointSelector.rule`)."""
        return self.selector.rule

    selection_key = staticmethod(CheckpointSelector.selection_key)

    def calibration_terms(self) -> dict[str, float] | None:
        """Each ``loss_*`` term of the OPD loss on the calibration contexts (no gradient)."""
        return self.screener.calibration_terms(self.calibration)

    def calibration_loss(self) -> float | None:
        """The OPD loss on the disjoint calibration trajectories (no gradient)."""
        terms = self.calibration_terms()
        return None if terms is None else float(sum(terms.values()))

    def screen(self) -> dict[str, Any]:
        """:meth:`Screener.screen` of the student as it is now (see there for the keys)."""
        return self.screener.screen(self.calibration)

    def select(self) -> dict[str, Any]:
        """:meth:`CheckpointSelector.select` over :attr:`history`."""
        return self.selector.select(self.history)

    def write_selection(self) -> None:
        """Copy the selected checkpoint's adapters to ``selected/`` (:meth:`CheckpointSelector.write`)."""
        self.dist.on_main(self.selector.write, self.history)

    @property
    def start_adapters_path(self) -> Path:
        """The released student's adapters, saved before the first update."""
        return self.checkpointer.adapters_path(0)

    def _screen_baseline(self) -> None:
        """Measure the student before any update (history entry ``iteration = 0``)."""
        if self.history or self.iteration or not self.screener.rolls_out or not self.dist.is_main:
            return
        save_lora_adapters(self.student, self.start_adapters_path)
        screen = self._screen_entry(0.0)
        self.log_scalars({f"before/{k}": v for k, v in screen.items() if v is not None}, step=0)

    def _screen_entry(self, wall_s: float) -> dict[str, Any]:
        """Screen the student now, append its :attr:`history` entry; returns the screening."""
        screen = self.screen()
        self.history.append({"iteration": self.iteration, "optim_steps": int(self.stepper.steps),
                             "env_steps": int(self.env_steps),
                             "screen_env_steps": int(self.screen_env_steps), "wall_s": wall_s,
                             **screen})  # fmt: skip
        return screen

    # ------------------------------------------------------------------ checkpoints
    @property
    def checkpoint_dir(self) -> Path:
        """``out_dir/checkpoints``."""
        return self.checkpointer.root

    def save_checkpoint(self) -> Path:
        """Checkpoint this iteration (:meth:`OPDCheckpointer.save`) with the trainer's counters."""
        state = {"optim_steps": int(self.stepper.steps), "history": self.history,
                 "collected_frames": int(self.collected_frames), "env_steps": int(self.env_steps),
                 "screen_env_steps": int(self.screen_env_steps), "epoch_counter": self._epoch,
                 "stepper": self.stepper.state_dict()}  # fmt: skip
        return self.checkpointer.save(self.iteration, state=state, calibration=self.calibration)

    def _restore(self) -> None:
        restored = self.checkpointer.restore()
        if restored is None:
            return
        state = restored.state
        self.calibration = restored.calibration
        self.iteration = state["iteration"]
        self.collected_frames = state["collected_frames"]
        self.source.env_steps = state["env_steps"]
        self.screener.env_steps = int(state.get("screen_env_steps", 0))
        self._epoch = state["epoch_counter"]
        self.stepper.load_state_dict(state["stepper"])
        self.history = state["history"]
        # a crash between the checkpoint and the selection left selected/ one step behind
        self.write_selection()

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
            self._loop()
            self.dist.barrier()  # rank 0's selection is written
        sel = self.out_dir / "selected" / "selection.json"
        if sel.exists():
            return read_json(sel, what="checkpoint selection")
        return {"history": self.history}

    def _loop(self) -> None:
        """TorchRL ``Trainer.train``'s stages, one outer iteration per item of the source."""
        from tqdm.auto import tqdm

        hooks = self.hooks
        bar = tqdm(total=self.stop_after, initial=self.iteration, disable=not self.progress)
        hooks.call("setup")
        try:
            while self.iteration < min(self.config.iterations, self.stop_after):
                batch = hooks.transform("batch_process", self._next_batch())
                self.collected_frames += batch.numel()
                hooks.log("pre_steps_log", batch)
                self.optim_steps(batch)
                hooks.call("post_steps")
                hooks.log("post_steps_log", batch)
                bar.update(1)
        finally:
            hooks.call("shutdown")
            bar.close()

    def optim_steps(self, batch: TensorDictBase) -> None:
        """``num_epochs`` epochs of optimiser steps (:meth:`TrainerHooks.optim_steps`)."""
        self.hooks.optim_steps(batch, num_epochs=self.num_epochs,
                               step=lambda sub_batch: self.stepper.step(self, sub_batch),
                               optim_steps=lambda: self.stepper.steps)  # fmt: skip

    def _log_hook_values(self, values: dict[str, Any]) -> None:
        """Log what a ``*_log`` hook returned (TorchRL's ``log_pbar`` flag is dropped)."""
        self.log_scalars({k: v for k, v in values.items() if k != "log_pbar"})
