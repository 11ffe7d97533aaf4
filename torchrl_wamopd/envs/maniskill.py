"""ManiSkill3 tasks as TorchRL envs: :class:`ManiSkillEnv` builds one and wraps it.

:class:`ManiSkillEnv` checks its arguments (:mod:`~torchrl_wamopd.envs.build`), builds
the ManiSkill env with ``gym.make`` and wraps it in
:class:`~torchrl_wamopd.envs.wrapper.ManiSkillWrapper` (action chunks rendered once
per chunk, one step path for one CPU env and a batch of GPU envs). ``ManiSkillWrapper``,
``check_task_assets`` and ``SUPPORTED_OBS_MODES`` are re-exported here, where they
used to live.
"""

from __future__ import annotations

from torchrl_wamopd.envs.build import SUPPORTED_OBS_MODES, check_task_assets, make_kwargs
from torchrl_wamopd.envs.wrapper import ManiSkillWrapper

__all__ = ["ManiSkillEnv", "ManiSkillWrapper", "check_task_assets", "SUPPORTED_OBS_MODES"]


class ManiSkillEnv(ManiSkillWrapper):
    """A ManiSkill3 task as a TorchRL env (``batch_size=[num_envs]``).

    Builds the ManiSkill env (CPU sim for one env, GPU sim for many; ManiSkill's
    CPU sim runs one env per process) and wraps it with :class:`ManiSkillWrapper`.

    Args:
        task: ManiSkill task id, e.g. ``"PickCube-v1"``.

    Keyword Args:
        obs_mode (str): ``"state"`` (``"observation"``: flat state) or ``"rgb"``
            (``"pixels"``: uint8 ``[B, S, S, 3]``). Both give ``"proprio"``,
            ``"task_cond"``, ``("info", "success")``, ``("info", "progress")``
            and ``"scene_seed"``.
        image_size (int): camera resolution S in ``"rgb"`` mode.
        action_chunk (int): control actions per TorchRL step.
        control_mode (str, optional): ManiSkill control mode (default: the
            task's). For the WAM use ``"pd_joint_pos"`` with ``relative_actions=True``.
        relative_actions (bool): see :class:`ManiSkillWrapper`.
        num_envs (int): parallel envs (``> 1`` needs the GPU sim, hence CUDA).
        max_episode_steps (int, optional): control-step limit (default: the task's).
        sim_backend (str): ``"auto"`` (``physx_cpu`` for one env, ``physx_cuda`` for many).
        render_backend (str): ``"auto"`` (none for state, ``"gpu"`` with CUDA, else ``"cpu"``).
        device: TorchRL device (default: the ManiSkill device, ``cuda:0`` on the GPU sim).
        camera (str, optional): sensor for ``"pixels"`` (default: the task's first).
        camera_fov (float, optional): ``"rgb"`` mode: vertical field of view of the
            cameras in radians (default: the task's; PickCube's is pi/2). A narrower
            view from the same pose puts more pixels on the workspace: at 64 px and
            fov 1.0 PickCube's 4 cm cube spans about 4 px instead of 2.
        seed (int, optional): seeds the generator that draws scene seeds
            when a reset does not name one (same as :meth:`set_seed`).
        task_info (bool): see :class:`ManiSkillWrapper` (``False``: no
            ``"task_cond"`` and no ``("info", "progress")``).
        randomize (RandomizeSpec, optional): randomise every scene by its scene seed
            (:func:`~torchrl_wamopd.envs.randomize.randomize_env`; one env only).
        **maniskill_kwargs: passed on to ``gym.make``.

    Raises:
        KeyError: unknown task id.
        ValueError: unsupported ``obs_mode`` or control mode, missing assets,
            ``num_envs > 1`` without CUDA or on the CPU sim.

    Examples:
        >>> import torch
        >>> from torchrl_wamopd.envs import ManiSkillEnv
        >>> env = ManiSkillEnv("PushCube-v1", obs_mode="state", action_chunk=2)
        >>> td = env.reset(seed=3)
        >>> td["proprio"].shape, td["task_cond"].shape, td["scene_seed"].tolist()
        (torch.Size([1, 18]), torch.Size([1, 3]), [3])
        >>> td = env.rand_step(td)
        >>> td["next", "reward"].shape, td["next", "info", "success"].dtype
        (torch.Size([1, 1]), torch.bool)
        >>> env.close()
    """

    def __init__(
        self,
        task: str,
        *,
        obs_mode: str = "state",
        image_size: int = 64,
        action_chunk: int = 1,
        control_mode: str | None = None,
        relative_actions: bool = False,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        sim_backend: str = "auto",
        render_backend: str = "auto",
        device=None,
        camera: str | None = None,
        camera_fov: float | None = None,
        seed: int | None = None,
        task_info: bool = True,
        randomize=None,
        **maniskill_kwargs,
    ):
        import gymnasium as gym

        kwargs = make_kwargs(
            task,
            obs_mode=obs_mode,
            image_size=image_size,
            action_chunk=action_chunk,
            control_mode=control_mode,
            relative_actions=relative_actions,
            num_envs=num_envs,
            max_episode_steps=max_episode_steps,
            sim_backend=sim_backend,
            render_backend=render_backend,
            camera=camera,
            camera_fov=camera_fov,
            seed=seed,
            task_info=task_info,
            maniskill_kwargs=maniskill_kwargs,
        )
        if randomize is not None:  # refused before the (slow) build
            from torchrl_wamopd.envs.randomize import RandomizeSpec

            if not isinstance(randomize, RandomizeSpec):
                raise TypeError(
                    f"ManiSkillEnv randomize must be a RandomizeSpec, got {randomize!r}"
                )
            if num_envs != 1:
                raise ValueError(
                    f"ManiSkillEnv randomize runs one scene (num_envs=1), got {num_envs}"
                )
            randomize.check_task(task, obs_mode=obs_mode)
        control_mode = kwargs.get("control_mode")
        try:
            env = gym.make(task, **kwargs)
        except AssertionError as err:
            if control_mode is not None and "control_mode" not in maniskill_kwargs:
                if "supported modes" in str(err) or control_mode in str(err):
                    raise ValueError(
                        f"unsupported control_mode {control_mode!r} for {task!r}: {err}"
                    ) from err
            raise
        self.image_size = int(image_size)
        self.camera_fov = None if camera_fov is None else float(camera_fov)
        super().__init__(
            env,
            action_chunk=action_chunk,
            relative_actions=relative_actions,
            max_episode_steps=max_episode_steps,
            camera=camera,
            task=task,
            device=device,
            task_info=task_info,
        )
        self.randomize = randomize
        if randomize is not None:
            from torchrl_wamopd.envs.randomize import randomize_env

            randomize_env(self, randomize, task=task)
        if seed is not None:
            self.set_seed(seed)
