"""Building a ManiSkill env: task registry, asset check, backends, ``gym.make`` keywords.

Everything here runs before ``gym.make`` (which takes seconds and fails deep inside
ManiSkill), so a bad argument is refused at once with an error that names it.
"""

from __future__ import annotations

import difflib
import inspect
import math

import torch

from torchrl_wamopd.utils.checks import check_bool, check_int, check_seed

__all__ = [
    "SUPPORTED_OBS_MODES",
    "check_task_assets",
    "make_kwargs",
    "registered_envs",
    "resolve_backends",
]

SUPPORTED_OBS_MODES = ("state", "rgb")
_GPU_SIM = ("gpu", "cuda", "physx_cuda")
#: ``sim_backend`` names (ManiSkill's, before an optional ``":<device index>"``).
SIM_BACKENDS = ("auto", "cpu", "physx_cpu", *_GPU_SIM)


def registered_envs() -> dict:
    """ManiSkill's task registry (``id -> EnvSpec``), tasks registered on first call."""
    import mani_skill.envs  # noqa: F401  (registers the tasks)
    from mani_skill.utils.registration import REGISTERED_ENVS

    return REGISTERED_ENVS


def _missing_sources(group: str) -> list[str]:
    from mani_skill.utils import assets

    if group in assets.DATA_GROUPS:
        ids = assets.expand_data_group_into_individual_data_source_ids(group)
    elif group in assets.DATA_SOURCES:
        ids = [group]
    else:
        return []
    return sorted(i for i in ids if not assets.is_data_source_downloaded(i))


def check_task_assets(task: str, *, robot_uids: str | None = None) -> None:
    """Raise before building if ``task`` needs assets that are not downloaded.

    ManiSkill would otherwise ask on stdin (and exit, or hang a worker). The
    error names the missing asset group and the command that downloads it.

    Args:
        task: a registered ManiSkill task id.

    Keyword Args:
        robot_uids: the robot, if not the task's default.

    Raises:
        KeyError: ``task`` is not a registered ManiSkill task.
        ValueError: an asset group the task or robot needs is missing.

    Examples:
        >>> check_task_assets("PickCube-v1")  # bundled assets: no error
    """
    registry = registered_envs()
    if task not in registry:
        from torchrl_wamopd.envs.tasks import TASKS

        close = difflib.get_close_matches(task, registry.keys(), n=3)
        raise KeyError(
            f"unknown ManiSkill task {task!r}; did you mean one of {close}? (the tasks with a "
            f"task spec here: {sorted(TASKS)}; ManiSkill registers {len(registry)} in all)"
        )
    spec = registry[task]
    groups = list(spec.asset_download_ids or [])
    if robot_uids is None:
        param = inspect.signature(spec.cls.__init__).parameters.get("robot_uids")
        robot_uids = param.default if param is not None else None
    if isinstance(robot_uids, str):
        groups.append(robot_uids)
    for group in groups:
        missing = _missing_sources(group)
        if missing:
            raise ValueError(
                f"task {task!r} needs asset group {group!r} (missing: {', '.join(missing)}); "
                f"download it with `python -m mani_skill.utils.download_asset {group}`"
            )


def resolve_backends(
    obs_mode: str, num_envs: int, sim_backend: str, render_backend: str
) -> tuple[str, str]:
    """``(sim_backend, render_backend)`` with ``"auto"`` resolved.

    ``"auto"`` sim: ``physx_cpu`` for one env, ``physx_cuda`` for several (ManiSkill's
    CPU sim runs one env per process). ``"auto"`` render: none in ``"state"`` mode (no
    Vulkan device needed), else ``"gpu"`` with CUDA and ``"cpu"`` without.

    Raises:
        ValueError: an unknown ``sim_backend``, the GPU sim without CUDA, or several envs
            on the CPU sim.

    Examples:
        >>> resolve_backends("state", 1, "auto", "auto")
        ('physx_cpu', 'none')
    """
    if sim_backend.split(":")[0] not in SIM_BACKENDS:
        raise ValueError(
            f"unknown sim_backend {sim_backend!r}; ManiSkill's are {SIM_BACKENDS} "
            "(a GPU one may end in ':<device index>')"
        )
    cuda = torch.cuda.is_available()
    if sim_backend == "auto":
        sim_backend = "physx_cuda" if num_envs > 1 else "physx_cpu"
    gpu_sim = sim_backend.split(":")[0] in _GPU_SIM  # ("physx_cuda:1": a device index)
    if gpu_sim and not cuda:
        raise ValueError(
            f"num_envs={num_envs} / sim_backend={sim_backend!r} needs CUDA (ManiSkill's GPU sim); "
            "on CPU use num_envs=1 and several processes (make_collector(num_workers=...))"
        )
    if not gpu_sim and num_envs > 1:
        raise ValueError(
            f"sim_backend={sim_backend!r} runs one env per process (ManiSkill's CPU sim), "
            f"got num_envs={num_envs}; use sim_backend='physx_cuda' or several processes "
            "(make_collector(num_workers=...))"
        )
    if render_backend == "auto":
        if obs_mode == "state":
            render_backend = "none"
        else:
            render_backend = "gpu" if cuda else "cpu"
    return sim_backend, render_backend


def make_kwargs(
    task: str,
    *,
    obs_mode: str,
    image_size: int,
    action_chunk: int,
    control_mode: str | None,
    relative_actions: bool,
    num_envs: int,
    max_episode_steps: int | None,
    sim_backend: str,
    render_backend: str,
    camera: str | None,
    camera_fov: float | None,
    seed: int | None,
    task_info: bool,
    maniskill_kwargs: dict,
) -> dict:
    """Check :class:`~torchrl_wamopd.envs.ManiSkillEnv`'s arguments; the ``gym.make`` keywords.

    Raises:
        TypeError, ValueError, KeyError: an argument is of the wrong type or value,
            the task is unknown or its assets are missing (each error names it).

    Examples:
        >>> kw = make_kwargs("PushCube-v1", obs_mode="rgb", image_size=32, action_chunk=1,
        ...                  control_mode=None, relative_actions=True, num_envs=1,
        ...                  max_episode_steps=None, sim_backend="auto", render_backend="cpu",
        ...                  camera=None, camera_fov=None, seed=None, task_info=True,
        ...                  maniskill_kwargs={})
        >>> kw["control_mode"], kw["sim_backend"], kw["sensor_configs"]
        ('pd_joint_pos', 'physx_cpu', {'width': 32, 'height': 32})
    """
    if not isinstance(task, str) or not task:
        raise TypeError(f"ManiSkillEnv task must be a task id (str), got {task!r}")
    if obs_mode not in SUPPORTED_OBS_MODES:
        raise ValueError(
            f"unsupported obs_mode {obs_mode!r}; ManiSkillEnv supports {SUPPORTED_OBS_MODES}"
        )
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
    image_size = check_int(image_size, "ManiSkillEnv image_size", low=1)
    check_int(action_chunk, "ManiSkillEnv action_chunk", low=1)
    if max_episode_steps is not None:
        check_int(max_episode_steps, "ManiSkillEnv max_episode_steps", low=1)
    check_bool(relative_actions, "ManiSkillEnv relative_actions")
    check_bool(task_info, "ManiSkillEnv task_info")
    for name, value in (("control_mode", control_mode), ("camera", camera)):
        if value is not None and (not isinstance(value, str) or not value):
            raise TypeError(f"ManiSkillEnv {name} must be a str or None, got {value!r}")
    for name, value in (("sim_backend", sim_backend), ("render_backend", render_backend)):
        if not isinstance(value, str):
            raise TypeError(f"ManiSkillEnv {name} must be a str, got {value!r}")
    if seed is not None:
        check_seed(seed, "ManiSkillEnv seed")
    check_task_assets(task, robot_uids=maniskill_kwargs.get("robot_uids"))
    if relative_actions and control_mode is None:
        control_mode = "pd_joint_pos"
    sim_backend, render_backend = resolve_backends(obs_mode, num_envs, sim_backend, render_backend)
    kwargs = dict(
        obs_mode=obs_mode,
        num_envs=num_envs,
        sim_backend=sim_backend,
        render_backend=render_backend,
        **maniskill_kwargs,
    )
    if camera_fov is not None:
        if obs_mode != "rgb":
            raise ValueError(f"camera_fov is for obs_mode='rgb', got obs_mode={obs_mode!r}")
        if not 0.0 < float(camera_fov) < math.pi:
            raise ValueError(f"camera_fov must be in (0, pi) radians, got {camera_fov!r}")
        if "sensor_configs" in maniskill_kwargs:
            raise ValueError("pass camera_fov or sensor_configs, not both")
    if obs_mode == "rgb":
        sensors = dict(width=image_size, height=image_size)
        if camera_fov is not None:
            sensors["fov"] = float(camera_fov)
        kwargs.setdefault("sensor_configs", sensors)
    if control_mode is not None:
        kwargs["control_mode"] = control_mode
    return kwargs
