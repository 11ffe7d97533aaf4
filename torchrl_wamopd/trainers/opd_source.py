"""Where :class:`~torchrl_wamopd.trainers.OPDTrainer`'s contexts come from.

:class:`ContextSource` produces one package's (one round's) contexts: roll-outs of the
student (optionally DAgger beta-mixed with the teacher) or of the teacher, collected
with a TorchRL :class:`~torchrl.collectors.Collector` (or ``RayCollector``) built per
call from the student's current weights, or motion-planner demonstrations solved by
the student. It is a plain data source, not a collector: it holds no env between calls.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Iterator
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector

from torchrl_wamopd.modules import WAMPolicy, WorldActionModel
from torchrl_wamopd.trainers.config import OPDConfig, beta_at
from torchrl_wamopd.trainers.mixing import BetaMixingPolicy
from torchrl_wamopd.trainers.opd_demos import student_solved
from torchrl_wamopd.trainers.opd_stepper import mix_seed

__all__ = ["CONTEXT_KEYS", "CollectionWorkerError", "ContextSource", "check_opd_inputs"]

#: Entries of a collected context that OPD keeps (everything the student, the teacher
#: and the diagnostics read); pixels and the "next" sub-TensorDict are dropped.
CONTEXT_KEYS = (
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


class CollectionWorkerError(RuntimeError):
    """The Ray actor collecting OPD contexts died (killed, crashed), naming it.

    Nothing of the collection it was running is kept; what the trainer wrote before
    (its checkpoints) is untouched, so ``OPDTrainer(..., resume=True)`` continues from
    the last checkpoint.
    """


def _actor_pid(actor) -> int:
    """The pid of the process of ``actor`` (run on it by ``__ray_call__``)."""
    import os

    return os.getpid()


@contextlib.contextmanager
def _actor_death_named(collector, *, frames: int, seed: int, round_index: int) -> Iterator[None]:
    """Turn the death of ``collector``'s Ray actor into a :class:`CollectionWorkerError`.

    The actor's pid is asked for first (which also waits for the actor to be up), so
    the error names the process that died, its Ray actor id and what it was doing.
    """
    import ray

    actor = collector.remote_collectors[0]
    actor_id = actor._actor_id.hex()
    pid = None
    try:
        pid = ray.get(actor.__ray_call__.remote(_actor_pid))
        yield
    except ray.exceptions.RayActorError as err:
        cause = re.sub(r"\x1b\[[0-9;]*m", "", str(err)).strip() or type(err).__name__
        raise CollectionWorkerError(
            f"OPD collection Ray actor 0 (RayCollector worker, pid {pid}, actor id {actor_id}) "
            f"died {'while collecting' if pid is not None else 'before it collected'} "
            f"{frames} contexts of round {round_index} (seed={seed}); none of them was kept "
            "and no checkpoint was changed (OPDTrainer(resume=True) continues from the last "
            f"one). Ray says: {cause}"
        ) from err


class ContextSource:
    """Contexts for OPD from ``config.collect.context_source``: the student's roll-outs, the
    teacher's, or demonstrations, each with its flow noise and episode ids.

    Every draw (scene seeds, policy noise, flow noise) derives from the ``seed`` of the
    call, so a package is reproducible and a resumed run collects what an uninterrupted
    one would have. The control steps of every roll-out (and of the demos) are counted
    in :attr:`env_steps`; the beta of the last collection is :attr:`last_beta`.

    Args:
        student: the student WAM (acts unless the teacher does).
        teacher: the teacher WAM (acts in mixed or teacher roll-outs).
        env_fn: factory of the env a WAM policy runs in.

    Keyword Args:
        config: the run's :class:`~torchrl_wamopd.trainers.OPDConfig`.
        demo_source: with ``config.collect.context_source="demos"``, the callable
            ``(contexts, seed=...) -> (contexts TensorDict, env steps)``.
    """

    def __init__(
        self,
        student: WorldActionModel,
        teacher: WorldActionModel,
        env_fn: Callable[[], Any],
        *,
        config: OPDConfig,
        demo_source: Callable[..., tuple[TensorDictBase, int]] | None = None,
    ):
        self.student, self.teacher, self.env_fn = student, teacher, env_fn
        self.config = config
        self.demo_source = demo_source
        self.env_steps = 0  # control steps of collection (and calibration) roll-outs
        self.last_beta = 0.0

    def policy(self, round_index: int, generator: torch.Generator, *, teacher_acts: bool = False):
        """The acting policy of round ``round_index`` and its beta (the teacher's share)."""
        c = self.config
        student = WAMPolicy(
            self.student,
            generator=generator,
            fresh_noise=True,
            noise_scale=c.collect.act_noise_scale,
        )
        if teacher_acts:  # off-policy: the teacher executes every chunk
            beta = 1.0
        elif c.mode == "iterative":
            beta = beta_at(c.collect.beta_schedule, round_index, beta0=c.collect.beta0, rounds=c.rounds,
                           decay=c.collect.beta_decay)  # fmt: skip
        else:
            beta = 0.0
        if beta <= 0.0:
            return student, 0.0
        teacher = WAMPolicy(self.teacher, generator=generator, fresh_noise=True)
        return BetaMixingPolicy(student, teacher, beta=beta, generator=generator), beta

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

        Raises:
            CollectionWorkerError: with ``collector_backend="ray"``, the collecting Ray
                actor died (names its pid and actor id, the round and the seed).
        """
        gen = torch.Generator().manual_seed(mix_seed(seed, 1))
        policy, beta = self.policy(round_index, gen, teacher_acts=teacher_acts)
        if self.config.collect.collector_backend == "ray":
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
            reset = lambda: collector.map_fn("reset")  # noqa: E731
            named = _actor_death_named(collector, frames=frames, seed=seed, round_index=round_index)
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
            named = contextlib.nullcontext()
        try:
            with named:
                if self.config.collect.collector_backend == "ray":
                    collector.update_policy_weights_(policy)  # the student's weights now
                # The collector reset its env once at construction, with an unseeded
                # scene: seed the env, then reset again so every scene derives from ``seed``.
                collector.set_seed(mix_seed(seed, 2) % (2**31 - 1))
                reset()
                batch = next(iter(collector))
        finally:
            collector.shutdown()
        batch = batch.reshape(-1)
        if ("collector", "mask") in batch.keys(True):
            batch = batch[batch.get(("collector", "mask"))]
        return self._finish(batch, episode=batch.get(("collector", "traj_ids"), None),
                            success=batch.get(("next", "info", "success")),
                            executed=batch.get(("mixing", "teacher_executed"), None),
                            seed=seed, beta=beta, env_steps=int(frames) * self.student.config.chunk)  # fmt: skip

    @torch.no_grad()
    def demo_contexts(self, *, frames: int, seed: int) -> TensorDictBase:
        """``frames`` contexts from ``demo_source`` as :meth:`rollout_contexts` gives them
        (:func:`~torchrl_wamopd.trainers.opd_demos.student_solved`); the source's env
        steps count like a roll-out's."""
        ctx, steps = self.demo_source(int(frames), seed=mix_seed(seed, 4) % (2**63 - 1))
        solved = student_solved(self.student, ctx, noise_scale=self.config.collect.act_noise_scale,
                                seed=mix_seed(seed, 1))  # fmt: skip
        return self._finish(solved, episode=ctx["episode"], success=ctx["success"],
                            executed=None, seed=seed, beta=0.0, env_steps=steps)  # fmt: skip

    def contexts(self, iteration: int) -> TensorDictBase:
        """One package's (round's) contexts from ``config.collect.context_source``."""
        c = self.config
        seed = mix_seed(c.seed, iteration)
        if c.collect.context_source == "demos":
            return self.demo_contexts(frames=c.contexts, seed=seed)
        return self.rollout_contexts(frames=c.contexts, seed=seed, round_index=iteration,
                                     teacher_acts=c.collect.context_source == "teacher")  # fmt: skip

    def calibration_contexts(self) -> TensorDictBase:
        """The student's roll-outs on the calibration trajectories (always the student's)."""
        c = self.config
        frames = c.screening.calibration_trajectories * c.macro_steps_per_trajectory
        return self.rollout_contexts(frames=frames, seed=mix_seed(c.seed, 10_000))

    @torch.no_grad()
    def with_noise_draws(self, data: TensorDictBase, iteration: int) -> TensorDictBase:
        """``data`` followed by ``label_draws - 1`` copies of it with fresh student noise.

        Each copy draws new video, action and flow noise (seeded by ``(seed, iteration)``)
        and the student re-solves its ``"video_plan"`` / ``"action_chunk"`` from it: what
        it would have executed there with that noise, which the shared-noise labeller
        then solves the teacher from. All else is the collected context's.
        """
        k = self.config.label.label_draws
        if k == 1:
            return data
        gen = torch.Generator().manual_seed(mix_seed(self.config.seed, 11, iteration))
        policy = WAMPolicy(self.student, generator=gen, fresh_noise=True,
                           noise_scale=self.config.collect.act_noise_scale)  # fmt: skip
        keys = list(data.keys(True, True))
        copies = [data]
        for _ in range(k - 1):
            copy = policy(data.clone()).select(*keys)
            copies.append(copy.set(("noise", "flow"), self._flow_noise(copy.shape[0], gen)))
        return torch.cat(copies)

    def _finish(self, td, *, episode, success, executed, seed, beta, env_steps):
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
        self.last_beta = beta
        self.env_steps += int(env_steps)
        return out

    def _flow_noise(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``eps_a`` of the flow-matching term for ``n`` contexts, stored with them so
        training is replayable."""
        c = self.student.config
        return torch.randn(n, c.chunk, c.action_dim, generator=generator)


def check_opd_inputs(
    student: WorldActionModel,
    teacher: WorldActionModel,
    env_fn: Callable[[], Any],
    *,
    config: OPDConfig,
    demo_source: Callable[..., tuple[TensorDictBase, int]] | None = None,
) -> None:
    """Refuse an :class:`~torchrl_wamopd.trainers.OPDTrainer`'s inputs that cannot train.

    Raises:
        TypeError: ``config`` is no :class:`OPDConfig`, a model no ``WorldActionModel``,
            or ``env_fn`` not callable.
        ValueError: ``config.collect.act_noise_scale`` is ``None`` (unresolved), ``"demos"``
            without a ``demo_source``, one model as both, or models whose chunk / noise
            shapes differ.
    """
    if not isinstance(config, OPDConfig):
        raise TypeError(f"OPDTrainer config must be an OPDConfig, got {type(config).__name__}")
    if config.collect.act_noise_scale is None:  # the card's student temperature, unresolved
        raise ValueError("OPDTrainer config.collect.act_noise_scale is None: resolve it first, "
                         "config.resolved(release.noise_scale('student'))")  # fmt: skip
    if config.collect.context_source == "demos" and not callable(demo_source):
        raise ValueError("OPDTrainer config.collect.context_source='demos' needs a demo_source "
                         f"(DemoContextSource.from_release(release)), got {demo_source!r}")  # fmt: skip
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
