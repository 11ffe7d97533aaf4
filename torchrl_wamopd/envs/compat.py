"""Every use of ManiSkill's private members, behind one version check.

The wrapper needs a few things ManiSkill 3 does not expose publicly: its control step
without the observation (``BaseEnv._step_action`` and the ``_elapsed_steps`` counter
that ``BaseEnv.step`` advances), its state dict before flattening
(``BaseEnv._get_obs_state_dict``), its render device (``BaseEnv._render_device``, to
keep SAPIEN's renderer up between envs), and, on the CPU sim, the SAPIEN entities
behind an actor (``Actor._objs``, read for cheaper poses). They live here and nowhere else in
the package, so a ManiSkill upgrade is checked in one file.

:func:`check_maniskill` checks the installed version against the range this package
was tested with (:data:`TESTED_RANGE`; a ``RuntimeWarning`` outside it) and that the
members exist (a ``RuntimeError`` naming the missing ones otherwise).
:func:`repair_stick_planner` works around a ManiSkill 3.0.1 bug in the drawing
tasks' motion planner.
"""

from __future__ import annotations

import functools
import re
import warnings

import numpy as np

__all__ = [
    "TESTED_RANGE",
    "TESTED_VERSIONS",
    "check_maniskill",
    "check_wrappable",
    "control_step",
    "cpu_positions",
    "held_render_devices",
    "hold_render_device",
    "maniskill_base",
    "maniskill_version",
    "obs_state_dict",
    "repair_stick_planner",
]

TESTED_VERSIONS = ("3.0.1",)
"""ManiSkill versions this package's tests ran on."""
TESTED_RANGE = ("3.0.0", "3.1")
"""``[low, high)``: versions expected to keep the private members used here."""

_BASE_ENV_MEMBERS = ("_step_action", "_get_obs_state_dict", "_render_device")
_ACTOR_MEMBERS = ("_objs",)


def _release(version: str) -> tuple[int, ...]:
    return tuple(int(p) for p in re.findall(r"\d+", version.split("+")[0])[:3])


def maniskill_version() -> str:
    """The installed ManiSkill version string.

    Examples:
        >>> maniskill_version().startswith("3.")
        True
    """
    import mani_skill

    return str(getattr(mani_skill, "__version__", "unknown"))


@functools.cache
def check_maniskill() -> str:
    """Check the installed ManiSkill once per process; returns its version.

    Warns (``RuntimeWarning``) when the version is outside :data:`TESTED_RANGE`.

    Raises:
        RuntimeError: ManiSkill lacks a private member this package calls; the
            message names the members, the installed version and the tested range.

    Examples:
        >>> check_maniskill() in TESTED_VERSIONS
        True
    """
    from mani_skill.envs.sapien_env import BaseEnv
    from mani_skill.utils.structs.actor import Actor

    version = maniskill_version()
    low, high = TESTED_RANGE
    wanted = f"mani_skill>={low},<{high} (tested: {', '.join(TESTED_VERSIONS)})"
    missing = [f"BaseEnv.{m}" for m in _BASE_ENV_MEMBERS if not hasattr(BaseEnv, m)]
    fields = getattr(Actor, "__dataclass_fields__", {})
    missing += [f"Actor.{m}" for m in _ACTOR_MEMBERS if m not in fields]
    if missing:
        raise RuntimeError(
            f"mani_skill {version} lacks {', '.join(missing)}, which torchrl_wamopd's "
            f"ManiSkill wrapper calls (torchrl_wamopd/envs/compat.py); install {wanted}"
        )
    release = _release(version)
    if not release or not _release(low) <= release < _release(high):
        warnings.warn(
            f"mani_skill {version} is outside the range torchrl_wamopd was tested with: "
            f"{wanted}; the wrapper's private ManiSkill calls may have changed",
            RuntimeWarning,
            stacklevel=2,
        )
    return version


def check_wrappable(base) -> None:
    """Check a built ManiSkill ``BaseEnv`` for the instance state :func:`control_step` advances.

    Raises:
        RuntimeError: ``base`` has no ``_elapsed_steps`` step counter.

    Examples:
        >>> import gymnasium as gym, mani_skill.envs
        >>> env = gym.make("PushCube-v1", render_backend="none")
        >>> check_wrappable(env.unwrapped)
        >>> env.close()
    """
    check_maniskill()
    if not hasattr(base, "_elapsed_steps"):
        raise RuntimeError(
            f"{type(base).__name__} (mani_skill {maniskill_version()}) has no _elapsed_steps "
            "step counter, which the wrapper advances as BaseEnv.step does"
        )


def maniskill_base(env):
    """The ManiSkill ``BaseEnv`` under ``env`` (a TorchRL env, ``TransformedEnv``
    layers included, a gym wrapper or the ``BaseEnv`` itself), or ``None``.

    Examples:
        >>> from torchrl_wamopd.envs import ManiSkillEnv
        >>> env = ManiSkillEnv("PushCube-v1")
        >>> maniskill_base(env) is env.unwrapped, maniskill_base(object())
        (True, None)
        >>> env.close()
    """
    from mani_skill.envs.sapien_env import BaseEnv

    for obj in (env, getattr(env, "base_env", None)):
        inner = getattr(obj, "unwrapped", obj) if obj is not None else None
        if isinstance(inner, BaseEnv):
            return inner
    return None


def control_step(base, action):
    """One ManiSkill control step without the observation; returns the action applied.

    What ``BaseEnv.step`` does before it computes the observation: sets the action,
    steps the simulation and counts the control step. The caller reads
    ``base.get_info()`` and ``base.get_reward(...)`` as ``step`` would, and computes
    observations only when it needs them (once per action chunk).
    """
    action = base._step_action(action)
    base._elapsed_steps += 1
    return action


def obs_state_dict(base, info: dict) -> dict:
    """ManiSkill's state observation as a nested dict, before its flattening."""
    return base._get_obs_state_dict(info)


def cpu_positions(actor) -> np.ndarray:
    """``[B, 3]`` float32 world positions of a CPU-sim actor's SAPIEN entities.

    Equal to ``actor.pose.p`` without the full ``Pose`` (and quaternion) that
    ``actor.pose`` builds: about 5 us instead of 17 us per read on this project's CPU.

    Examples:
        >>> import gymnasium as gym, mani_skill.envs
        >>> env = gym.make("PushCube-v1", render_backend="none"); _ = env.reset(seed=0)
        >>> cube = env.unwrapped.obj
        >>> bool((cpu_positions(cube) == cube.pose.p.numpy()).all())
        True
        >>> env.close()
    """
    return np.array([obj.pose.p for obj in actor._objs], dtype=np.float32)


_HELD_RENDER_SYSTEMS: dict[str, object] = {}


def hold_render_device(base) -> bool:
    """Keep the render device of ``base`` (a rendering ManiSkill env) up for the process.

    SAPIEN drops its renderer once no render system is alive (closing the last rgb
    env and a garbage collection do it), and the next rgb env then starts it again:
    about 10 s on this project's CPU (lavapipe), against 0.3–0.5 s while it is up.
    One scene-less ``sapien.render.RenderSystem`` per device, held here, keeps it up.
    Renders are unchanged: the envs make their own render systems on the same device.

    Returns:
        ``True`` when ``base`` renders (its device is now held), else ``False``.

    Examples:
        >>> import gymnasium as gym, mani_skill.envs
        >>> env = gym.make("PushCube-v1", obs_mode="rgb", render_backend="cpu")
        >>> hold_render_device(env.unwrapped), "cpu" in held_render_devices()
        (True, True)
        >>> env.close()
    """
    from mani_skill.render.utils import can_render

    device = getattr(base, "_render_device", None)
    if not can_render(device):  # (ManiSkill's own test: a device is set)
        return False
    key = str(device.name)
    if key not in _HELD_RENDER_SYSTEMS:
        import sapien

        _HELD_RENDER_SYSTEMS[key] = sapien.render.RenderSystem(device)
    return True


def held_render_devices() -> tuple[str, ...]:
    """Names of the render devices :func:`hold_render_device` keeps up in this process."""
    return tuple(_HELD_RENDER_SYSTEMS)


def repair_stick_planner() -> None:
    """Make ManiSkill's stick planner (the drawing tasks) constructible, once.

    In ManiSkill 3.0.1 ``PandaStickMotionPlanningSolver.__init__`` passes its
    ``visualize_target_grasp_pose`` argument on to ``BaseMotionPlanningSolver``, whose
    ``__init__`` has no such parameter, so every stick plan fails with a ``TypeError``.
    When the base class still lacks it, the stick solver gets an ``__init__`` that
    passes the same arguments less that one (a stick has nothing to grasp). A no-op
    once done, and where ManiSkill has no such bug.
    """
    import inspect

    from mani_skill.examples.motionplanning.base_motionplanner.motionplanner import (
        BaseMotionPlanningSolver,
    )
    from mani_skill.examples.motionplanning.panda import motionplanner_stick

    solver = motionplanner_stick.PandaStickMotionPlanningSolver
    base_params = inspect.signature(BaseMotionPlanningSolver.__init__).parameters
    if "visualize_target_grasp_pose" in base_params or getattr(solver, "_wamopd_repaired", False):
        return

    def __init__(self, env, debug=False, vis=True, base_pose=None,
                 visualize_target_grasp_pose=True, print_env_info=True,
                 joint_vel_limits=0.9, joint_acc_limits=0.9):  # fmt: skip
        BaseMotionPlanningSolver.__init__(
            self, env, debug, vis, base_pose, print_env_info, joint_vel_limits, joint_acc_limits
        )

    solver.__init__ = __init__
    solver._wamopd_repaired = True
