"""The arguments of :class:`~torchrl_wamopd.envs.ManiSkillWrapper`, resolved and checked.

:func:`resolve_wrapper_args` runs before the wrapper builds anything: it checks that
the ManiSkill env can be wrapped (:mod:`~torchrl_wamopd.envs.compat`), fills in the
task id and the step limit from the env's spec (or the registry), and refuses an
``action_chunk``, a step limit, an ``obs_mode`` or ``relative_actions`` it cannot run.
The checks before building a ManiSkill env are in :mod:`~torchrl_wamopd.envs.build`.
"""

from __future__ import annotations

from torchrl_wamopd.envs import compat
from torchrl_wamopd.envs.build import SUPPORTED_OBS_MODES, registered_envs
from torchrl_wamopd.envs.tasks import TaskSpec, get_task_spec

__all__ = ["resolve_wrapper_args"]


def resolve_wrapper_args(
    env,
    base,
    *,
    action_chunk: int,
    relative_actions: bool,
    max_episode_steps: int | None,
    task: str | None,
) -> tuple[str, int | None, TaskSpec]:
    """``(task, max_episode_steps, task_spec)`` for wrapping ``env`` (``base``: its ``.unwrapped``).

    ``task`` defaults to the env's spec id (else the env class name) and
    ``max_episode_steps`` to the spec's limit (else the registered one).

    Raises:
        ValueError: ``action_chunk`` is not a positive int, the task allows fewer control
            steps than ``max_episode_steps`` (or needs a limit), the ``obs_mode`` is not
            one of ``SUPPORTED_OBS_MODES``, or ``relative_actions`` is asked for without
            ``control_mode="pd_joint_pos"``.

    Examples:
        >>> import gymnasium as gym
        >>> import mani_skill.envs
        >>> env = gym.make("PushCube-v1", obs_mode="state", render_backend="none")
        >>> task, steps, spec = resolve_wrapper_args(
        ...     env, env.unwrapped, action_chunk=4, relative_actions=False,
        ...     max_episode_steps=None, task=None)
        >>> task, steps, spec.task_cond_dim > 0
        ('PushCube-v1', 50, True)
        >>> resolve_wrapper_args(env, env.unwrapped, action_chunk=0, relative_actions=False,
        ...                      max_episode_steps=None, task=None)
        Traceback (most recent call last):
        ...
        ValueError: action_chunk must be a positive int, got 0
        >>> env.close()
    """
    compat.check_wrappable(base)
    if task is None:
        spec = getattr(base, "spec", None) or getattr(env, "spec", None)
        task = getattr(spec, "id", None) or type(base).__name__
    if max_episode_steps is None:
        spec = getattr(env, "spec", None)
        max_episode_steps = getattr(spec, "max_episode_steps", None)
        if max_episode_steps is None:
            max_episode_steps = getattr(registered_envs().get(task), "max_episode_steps", None)
    if not isinstance(action_chunk, int) or action_chunk < 1:
        raise ValueError(f"action_chunk must be a positive int, got {action_chunk!r}")
    task_spec = get_task_spec(task)
    limit = task_spec.max_control_steps
    if limit is not None and (max_episode_steps is None or max_episode_steps > limit):
        raise ValueError(
            f"{task} runs at most {limit} control steps (ManiSkill keeps one paint dot "
            f"per step in a fixed buffer), got max_episode_steps={max_episode_steps}"
        )
    obs_mode = base.obs_mode
    if obs_mode not in SUPPORTED_OBS_MODES:
        raise ValueError(
            f"unsupported obs_mode {obs_mode!r}; ManiSkillEnv supports {SUPPORTED_OBS_MODES}"
        )
    if relative_actions and base.control_mode != "pd_joint_pos":
        raise ValueError(
            f"relative_actions=True needs control_mode='pd_joint_pos', got {base.control_mode!r}"
        )
    return task, max_episode_steps, task_spec
