"""The env a WAM policy runs in: ManiSkill macro-steps, frame latents and the history window."""

from __future__ import annotations

from torchrl.envs import Compose, StepCounter, TransformedEnv

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.transforms.encode_frames import EncodeFrames
from torchrl_wamopd.transforms.history import WAMHistory
from torchrl_wamopd.transforms.task_identity import TaskIdentity

__all__ = ["WAMEnv", "make_wam_env"]


class WAMEnv(TransformedEnv):
    """A ``TransformedEnv`` that forwards the reset TensorDict's ``"scene_seed"``.

    ``TransformedEnv`` passes on only reset flags and state entries to its base env,
    which would drop the ``"scene_seed"`` that collectors and the paired evaluator put
    in the reset TensorDict; this forwards it as the ``seed`` of the ManiSkill reset.
    """

    def _reset(self, tensordict=None, **kwargs):
        if tensordict is not None and "seed" not in kwargs:
            seed = tensordict.get("scene_seed", None)
            if seed is not None:
                kwargs["seed"] = seed.reshape(-1)
        return super()._reset(tensordict, **kwargs)


def make_wam_env(
    task: str,
    *,
    codec: FrameAutoencoder,
    config: WAMConfig,
    max_macro_steps: int | None = None,
    image_size: int | None = None,
    seed: int | None = None,
    **env_kwargs,
) -> WAMEnv:
    """Build ``ManiSkillEnv(rgb, action_chunk=H, relative joint targets)`` + WAM transforms.

    The transforms are ``StepCounter`` (the macro-step index ``"macro_step"``, which
    keys the teacher's locked noise), :class:`EncodeFrames` (``"pixels"`` ->
    ``"latent"``) and :class:`WAMHistory` (the window of the last ``K`` latents and
    executed chunks), so a :class:`~torchrl_wamopd.modules.WAMPolicy` can run in it
    statelessly -- in a collector or an evaluator. A multi-task model
    (``config.tasks``) gets :class:`TaskIdentity` first: ``task``'s one-hot among its
    tasks is appended to ``"task_cond"``.

    Args:
        task: ManiSkill task id.

    Keyword Args:
        codec: the frozen frame codec.
        config: the WAM's config (history K, chunk H, action dim, latent shape).
        max_macro_steps: episode length in macro-steps (control steps = this x H);
            ``None`` keeps the task's limit.
        image_size: camera resolution (must match the codec); ``None``: the codec's
            ``config.image_size``. The camera's field of view is the codec's
            ``config.camera_fov``.
        seed: seeds the generator of scene seeds for resets that name none.
        **env_kwargs: passed on to :class:`~torchrl_wamopd.envs.ManiSkillEnv`.

    Examples:
        >>> from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4,
        ...                 action_dim=8, latent_channels=8, latent_size=8, proprio_dim=18)
        >>> env = make_wam_env("PushCube-v1", codec=FrameAutoencoder(), config=cfg,
        ...                    max_macro_steps=3)
        >>> td = env.reset(seed=0)
        >>> td["history", "latents"].shape, td["macro_step"].tolist()
        (torch.Size([1, 2, 8, 8, 8]), [[0]])
        >>> env.close()
    """
    if image_size is None:
        image_size = codec.config.image_size
    if codec.config.image_size != image_size:
        raise ValueError(
            f"codec was built for {codec.config.image_size}px frames, env renders {image_size}px"
        )
    if tuple(codec.config.latent_shape) != tuple(config.latent_shape):
        raise ValueError(
            f"codec latent shape {tuple(codec.config.latent_shape)} != model latent shape "
            f"{tuple(config.latent_shape)}"
        )
    fov = getattr(codec.config, "camera_fov", None)
    if env_kwargs.get("camera_fov", fov) != fov:
        raise ValueError(
            f"camera_fov={env_kwargs['camera_fov']!r}, but the codec was fitted on frames "
            f"with camera_fov={fov!r}"
        )
    env_kwargs["camera_fov"] = fov
    tasks = getattr(config, "tasks", None)
    if tasks is not None and task not in tasks:
        raise ValueError(f"task {task!r} is not one of the multi-task model's tasks {list(tasks)}")
    max_steps = None if max_macro_steps is None else int(max_macro_steps) * config.chunk
    env_kwargs.setdefault("relative_actions", True)
    base = ManiSkillEnv(
        task,
        obs_mode="rgb",
        image_size=image_size,
        action_chunk=config.chunk,
        max_episode_steps=max_steps,
        seed=seed,
        **env_kwargs,
    )
    if base.action_dim != config.action_dim:
        base.close()
        raise ValueError(
            f"task {task!r} has action dim {base.action_dim}, the model expects {config.action_dim}"
        )
    own = tuple(base.observation_spec["task_cond"].shape[-1:]) if tasks is not None else ()
    if tasks is not None and own[0] + len(tasks) != config.task_cond_dim:
        base.close()
        raise ValueError(
            f"task {task!r} has task_cond width {own[0]}; with the one-hot of {len(tasks)} tasks "
            f"that is {own[0] + len(tasks)}, the model expects task_cond_dim={config.task_cond_dim}"
        )
    identity = [TaskIdentity(task, tasks)] if tasks is not None else []
    transforms = Compose(
        *identity,
        StepCounter(step_count_key="macro_step"),
        EncodeFrames(codec),
        WAMHistory(
            history=config.history,
            chunk=config.chunk,
            action_dim=config.action_dim,
            latent_shape=tuple(config.latent_shape),
        ),
    )
    return WAMEnv(base, transforms)
