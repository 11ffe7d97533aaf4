"""Contexts for off-policy distillation from fresh motion-planner demonstrations.

:class:`DemoContextSource` plans and replays demonstrations on fresh scenes with the
task's motion planner (:mod:`torchrl_wamopd.envs.demos`) and turns their macro-steps
into history contexts of the format the WAM env builds online
(:func:`~torchrl_wamopd.transforms.history.build_history_contexts`), so an
:class:`~torchrl_wamopd.trainers.OPDTrainer` with ``context_source="demos"`` labels
and trains on them exactly as on its own roll-outs.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_wamopd.models import FrameAutoencoder
from torchrl_wamopd.trainers.config_tree import flat_view
from torchrl_wamopd.utils.checks import DEMO_SEEDS, check_int

__all__ = ["DEMO_CONTEXT_SEEDS", "DemoContextSource", "student_solved"]

#: Scene seeds of off-policy demonstrations: inside the demonstration split, above the
#: first seeds a release trains its teacher on.
DEMO_CONTEXT_SEEDS = range(100_000, DEMO_SEEDS.stop)


class DemoContextSource:
    """OPD contexts from motion-planner demonstrations on fresh scenes.

    Each call draws scene seeds from ``seed``, plans each scene with the task's
    motion planner and replays the plan through the chunked rgb env (as
    :func:`~torchrl_wamopd.envs.demos.generate_demos` does; failed plans and failed
    replays are skipped) until the successful episodes hold ``contexts`` macro-steps;
    the first ``contexts`` of them become history contexts.

    Env steps are the control steps the simulator ran to produce them: every control
    step the planner executed (failed plans included) plus ``chunk`` per replayed
    macro-step (failed replays included), the count OPD's collection reports for its
    own roll-outs (``chunk`` per macro-step).

    Args:
        task: a task with a motion planner (:data:`~torchrl_wamopd.envs.demos.DEMO_TASKS`).
        codec: the frozen frame codec of the release (its image size and camera view).

    Keyword Args:
        history: past frames per context, ``K`` (the student's ``config.history``).
        action_chunk: control actions per macro-step, ``H``.
        max_steps: control-step limit of planning and replay.
        max_attempts: scenes tried per call at most (``None``: ``10 + 3 * contexts``).
        tasks: a multi-task model's tasks (``WAMConfig.tasks``): ``task``'s one-hot is
            appended to every context's ``"task_cond"``, as its env does.

    Examples:
        >>> from torchrl_wamopd.models import FrameAutoencoder
        >>> source = DemoContextSource("PushCube-v1", FrameAutoencoder(hidden=4), history=2)
        >>> ctx, env_steps = source(4, seed=0)  # doctest: +SKIP
        >>> ctx.shape, env_steps > 4 * 8  # doctest: +SKIP
        (torch.Size([4]), True)
        >>> DemoContextSource("PushCube-v1", FrameAutoencoder(hidden=4), history=0)
        Traceback (most recent call last):
        ...
        ValueError: DemoContextSource.history must be >= 1, got 0
    """

    def __init__(
        self,
        task: str,
        codec: FrameAutoencoder,
        *,
        history: int,
        action_chunk: int = 8,
        max_steps: int = 400,
        max_attempts: int | None = None,
        tasks=None,
    ):
        n = type(self).__name__
        self.tasks = None if tasks is None else tuple(tasks)
        if self.tasks is not None and task not in self.tasks:
            raise ValueError(
                f"{n}: task {task!r} is not one of the model's tasks {list(self.tasks)}"
            )
        if not isinstance(codec, FrameAutoencoder):
            raise TypeError(f"{n} codec must be a FrameAutoencoder, got {type(codec).__name__}")
        self.task = str(task)
        self.codec = codec
        self.history = check_int(history, f"{n}.history", low=1)
        self.action_chunk = check_int(action_chunk, f"{n}.action_chunk", low=1)
        self.max_steps = check_int(max_steps, f"{n}.max_steps", low=1)
        self.max_attempts = (
            None if max_attempts is None else check_int(max_attempts, f"{n}.max_attempts", low=1)
        )
        #: what the last call ran: scenes tried, successful episodes, planner and replay steps
        self.last_stats: dict[str, int] = {}

    @classmethod
    def from_release(cls, release, *, task: str | None = None, **kwargs) -> DemoContextSource:
        """The source for a :class:`~torchrl_wamopd.releases.Release`: its task (or ``task``,
        one of a multi-task pair's), codec, history, chunk, tasks and demo step limit.

        Examples:
            >>> from torchrl_wamopd.releases import Release
            >>> src = DemoContextSource.from_release(Release.load("PushCube-v1"))
            >>> src.task, src.history, src.action_chunk, src.max_steps
            ('PushCube-v1', 2, 8, 400)
        """
        rc = flat_view(release.card.get("release_config", {}))
        kwargs.setdefault("max_steps", int(rc.get("demo_max_steps") or 400))
        cfg = release.student.config
        return cls(task or release.task, release.codec, history=cfg.history, action_chunk=cfg.chunk,
                   tasks=getattr(cfg, "tasks", None), **kwargs)  # fmt: skip

    @torch.no_grad()
    def __call__(self, contexts: int, *, seed: int) -> tuple[TensorDict, int]:
        """``contexts`` demonstration contexts and the env steps spent producing them.

        Args:
            contexts: how many macro-step contexts.

        Keyword Args:
            seed: draws the scene seeds (from :data:`DEMO_CONTEXT_SEEDS`).

        Returns:
            ``(contexts [N], env_steps)``: history latents / actions / mask, proprio,
            task conditioning, scene seed, episode and macro-step of each, and
            ``"success"`` (the task's success after the macro-step).

        Raises:
            ValueError: the attempts gave too few successful macro-steps.
        """
        from torchrl_wamopd.envs.demos import (
            _replay_limit,
            make_planner_env,
            plan_demo,
            replay_demo,
        )
        from torchrl_wamopd.envs.maniskill import ManiSkillEnv
        from torchrl_wamopd.transforms.history import build_history_contexts

        contexts = check_int(contexts, "contexts", low=1)
        attempts = self.max_attempts or 10 + 3 * contexts
        gen = torch.Generator().manual_seed(int(seed) % (2**63 - 1))
        lo, hi = DEMO_CONTEXT_SEEDS.start, DEMO_CONTEXT_SEEDS.stop
        planner_env = make_planner_env(self.task, max_steps=self.max_steps)
        env = None
        episodes: list[TensorDict] = []
        stats = {"scenes": 0, "episodes": 0, "planner_steps": 0, "replay_steps": 0}
        try:
            while sum(e.shape[0] for e in episodes) < contexts:
                if stats["scenes"] >= attempts:
                    raise ValueError(
                        f"DemoContextSource({self.task!r}): {stats['scenes']} scenes gave "
                        f"{sum(e.shape[0] for e in episodes)} < {contexts} demonstration "
                        "macro-steps"
                    )
                stats["scenes"] += 1
                scene = int(torch.randint(lo, hi, (1,), generator=gen))
                targets = plan_demo(planner_env, self.task, scene, max_steps=self.max_steps)
                stats["planner_steps"] += len(planner_env.actions)
                if targets is None:
                    continue
                if env is None:  # built at the first plan (building costs seconds)
                    env = ManiSkillEnv(
                        self.task,
                        obs_mode="rgb",
                        image_size=self.codec.config.image_size,
                        camera_fov=getattr(self.codec.config, "camera_fov", None),
                        action_chunk=self.action_chunk,
                        control_mode="pd_joint_pos",
                        relative_actions=True,
                        max_episode_steps=_replay_limit(self.task, self.max_steps),
                    )
                traj, ok = replay_demo(env, targets, scene)
                stats["replay_steps"] += traj.shape[0] * self.action_chunk
                if not ok:
                    continue
                n = traj.shape[0]
                traj.set("episode", torch.full((n,), len(episodes), dtype=torch.int64))
                traj.set("macro_step", torch.arange(n, dtype=torch.int64))
                episodes.append(traj)
        finally:
            planner_env.close()
            if env is not None:
                env.close()
        data = torch.cat(episodes, 0)
        ctx = build_history_contexts(data, history=self.history, codec=self.codec)
        ctx = ctx.exclude("target")
        if self.tasks is not None:
            from torchrl_wamopd.transforms.task_identity import append_task_identity

            append_task_identity(ctx, self.task, self.tasks)
        ctx.set("success", data.get(("next", "info", "success")).reshape(-1).bool())
        stats["episodes"] = len(episodes)
        self.last_stats = stats
        return ctx[:contexts].clone(), stats["planner_steps"] + stats["replay_steps"]


@torch.no_grad()
def student_solved(student, contexts: TensorDict, *, noise_scale: float, seed: int) -> TensorDict:
    """``contexts`` with the plan, chunk and noise ``student`` would have used there.

    The student's deployment graph runs on each demonstration history from fresh noise
    (``seed``) at ``noise_scale``, so the shared-noise labeller can solve the teacher
    from the same noise. ``"macro_step"`` becomes ``[N, 1]``, as the env counts it.
    """
    from torchrl_wamopd.modules import WAMPolicy

    gen = torch.Generator().manual_seed(int(seed))
    policy = WAMPolicy(student, generator=gen, fresh_noise=True, noise_scale=noise_scale)
    solved = policy(contexts.clone())
    solved.set("macro_step", contexts["macro_step"].reshape(-1, 1).long())
    return solved
