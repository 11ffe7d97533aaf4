"""Randomised scenes, drawn per scene seed: :class:`RandomizeSpec` and :func:`randomize_env`.

A randomised evaluation perturbs what ManiSkill builds, each factor through ManiSkill's
own handle for it: the cameras through its ``sensor_configs`` override (a pose per
camera), the lights that the task's ``_load_lighting`` adds (their colours and the
ambient light), the robot's initial joint positions after the task's own
``robot_init_qpos_noise`` draw, and the manipulated object's size (the task's
``cube_half_size``, read when the scene is built and when the episode starts) and its
render material's colour.

Pairing stays exact: a scene's draws are a function of :attr:`RandomizeSpec.seed` and
the scene seed the env is reset on, nothing else (no global RNG, no call order), so
every policy evaluated on a scene sees the same randomised scene, in any process. A
reset on a scene seed whose draws the built scene lacks rebuilds it (ManiSkill's
``reconfigure``); with the evaluator's ``fresh_scene`` the scene is rebuilt anyway.
"""

from __future__ import annotations

import copy
import dataclasses
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from torchrl_wamopd.utils.checks import check_float, check_seed

__all__ = [
    "DEFAULTS",
    "FACTORS",
    "OBJECT_TASKS",
    "RandomizeSpec",
    "UnitDraws",
    "UnsupportedRandomization",
    "randomize_env",
    "supported_factors",
    "unit_draws",
]

#: factor -> (upper bound of its range, what it does); the field of :class:`RandomizeSpec`.
FACTORS = {
    "camera_pos": (0.2, "every camera's position moved by U[-v, v] m on each axis"),
    "camera_rot": (0.5, "every camera turned by U[-v, v] rad about each of its axes"),
    "light_intensity": (0.9, "the ambient light and each light scaled by U[1-v, 1+v]"),
    "light_color": (0.9, "all lights tinted: each RGB channel scaled by U[1-v, 1+v]"),
    "robot_qpos_noise": (0.5, "each arm joint's initial position moved by U[-v, v] rad"),
    "object_scale": (0.9, "the object's size scaled by U[1-v, 1+v] (physics and view)"),
    "object_color": (1.0, "the object's RGB colour shifted by U[-v, v] per channel"),
}
#: the magnitudes of ``--randomize default`` (each task keeps the factors it supports).
DEFAULTS = {
    "camera_pos": 0.02,
    "camera_rot": 0.03,
    "light_intensity": 0.3,
    "light_color": 0.1,
    "robot_qpos_noise": 0.05,
    "object_scale": 0.15,
    "object_color": 0.15,
}
#: task -> (actor attribute, half-size attribute) of the object the object factors change.
OBJECT_TASKS = {
    "PushCube-v1": ("obj", "cube_half_size"),
    "PullCube-v1": ("obj", "cube_half_size"),
    "PickCube-v1": ("cube", "cube_half_size"),
}
_VISUAL = ("camera_pos", "camera_rot", "light_intensity", "light_color", "object_color")
#: the factors built with the scene: a reset on another scene seed rebuilds it
_SCENE = (*_VISUAL, "object_scale")
_STREAM = dict(zip(FACTORS, range(1, len(FACTORS) + 1)))  # never renumber: it keys the draws
_FORMAT = 0x57414D52  # "WAMR": names this draw scheme


class UnsupportedRandomization(ValueError):
    """A randomisation factor the task (or its env) cannot vary; names both."""


def supported_factors(task: str, *, obs_mode: str = "rgb") -> tuple[str, ...]:
    """The factors :func:`randomize_env` can vary for ``task`` in ``obs_mode``.

    Camera, lighting and colour change only what the camera sees, so ``"state"`` mode
    has none of them; the object factors need a task of :data:`OBJECT_TASKS`.

    Examples:
        >>> supported_factors("DrawSVG-v1")
        ('camera_pos', 'camera_rot', 'light_intensity', 'light_color', 'robot_qpos_noise')
        >>> supported_factors("PushCube-v1", obs_mode="state")
        ('robot_qpos_noise', 'object_scale')
    """
    out = []
    for f in FACTORS:
        if f in _VISUAL and obs_mode != "rgb":
            continue
        if f.startswith("object_") and task not in OBJECT_TASKS:
            continue
        out.append(f)
    return tuple(out)


@dataclass(frozen=True)
class RandomizeSpec:
    """Which scene factors a randomised evaluation varies, their ranges and its seed.

    Each factor is the half-width ``v`` of a uniform range (see :data:`FACTORS`);
    ``0`` leaves it as the task builds it. At least one factor must be on.

    Keyword Args:
        seed: the randomisation seed; with the scene seed it fixes every draw.
        camera_pos, camera_rot, light_intensity, light_color, robot_qpos_noise,
            object_scale, object_color: the factors' ranges (:data:`FACTORS`).

    Raises:
        TypeError, ValueError: a field has the wrong type or is out of range (named).

    Examples:
        >>> spec = RandomizeSpec(camera_pos=0.02, object_scale=0.1, seed=3)
        >>> spec.factors, spec.describe()
        (('camera_pos', 'object_scale'), 'camera_pos=0.02, object_scale=0.1, seed=3')
        >>> RandomizeSpec.from_string("camera_pos=0.02,object_scale=0.1,seed=3") == spec
        True
        >>> RandomizeSpec.from_string("default", task="DrawSVG-v1").factors[-1]
        'robot_qpos_noise'
        >>> RandomizeSpec(object_scale=1.5)
        Traceback (most recent call last):
        ...
        ValueError: RandomizeSpec.object_scale must be <= 0.9, got 1.5
    """

    _: dataclasses.KW_ONLY
    seed: int = 0
    camera_pos: float = 0.0
    camera_rot: float = 0.0
    light_intensity: float = 0.0
    light_color: float = 0.0
    robot_qpos_noise: float = 0.0
    object_scale: float = 0.0
    object_color: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "seed", check_seed(self.seed, "RandomizeSpec.seed"))
        for f, (high, _) in FACTORS.items():
            v = check_float(getattr(self, f), f"RandomizeSpec.{f}", low=0.0, high=high)
            object.__setattr__(self, f, v)
        if not self.factors:
            raise ValueError(
                f"RandomizeSpec varies nothing: set one of {list(FACTORS)} above 0 "
                "(or evaluate without randomize)"
            )

    @property
    def factors(self) -> tuple[str, ...]:
        """The factors that are on (range above 0), in :data:`FACTORS` order."""
        return tuple(f for f in FACTORS if getattr(self, f) > 0)

    def to_dict(self) -> dict:
        """The factors that are on and the seed (what a record states)."""
        return {**{f: getattr(self, f) for f in self.factors}, "seed": self.seed}

    @classmethod
    def from_dict(cls, data: dict) -> RandomizeSpec:
        """The spec :meth:`to_dict` wrote; an unknown key is refused, naming it."""
        unknown = sorted(set(data) - {"seed", *FACTORS})
        if unknown:
            raise KeyError(
                f"RandomizeSpec has no field(s) {unknown}; fields: seed, {list(FACTORS)}"
            )
        return cls(**data)

    @classmethod
    def from_string(cls, text: str, *, task: str | None = None) -> RandomizeSpec:
        """Parse ``"FACTOR=V,...,seed=S"``; ``default`` first takes :data:`DEFAULTS`.

        ``default`` (which needs ``task``) keeps the factors the task supports in
        ``"rgb"`` mode; later entries override it (``default,object_scale=0``).
        """
        if not isinstance(text, str) or not text.strip():
            raise TypeError(
                f"randomize must be a non-empty str like 'camera_pos=0.02', got {text!r}"
            )
        fields: dict[str, Any] = {}
        for item in (s.strip() for s in text.split(",")):
            if item == "default":
                if task is None:
                    raise ValueError("randomize 'default' needs the task (its factors differ)")
                fields.update({f: DEFAULTS[f] for f in supported_factors(task)})
                continue
            name, eq, value = item.partition("=")
            name = name.strip()
            if not eq or name not in ("seed", *FACTORS):
                raise ValueError(
                    f"randomize entry {item!r} is not NAME=VALUE with NAME one of seed, "
                    f"{', '.join(FACTORS)} (or 'default')"
                )
            try:
                fields[name] = int(value) if name == "seed" else float(value)
            except ValueError:
                raise ValueError(f"randomize {name}={value!r} is not a number") from None
        return cls(**fields)

    def describe(self) -> str:
        """``"factor=v, ..., seed=S"``, for a report."""
        return ", ".join(f"{k}={v:g}" if k != "seed" else f"seed={v}"
                         for k, v in self.to_dict().items())  # fmt: skip

    def check_task(self, task: str, *, obs_mode: str = "rgb") -> None:
        """Raise :class:`UnsupportedRandomization` for a factor ``task`` cannot vary.

        Examples:
            >>> RandomizeSpec(object_color=0.1).check_task("DrawSVG-v1")
            Traceback (most recent call last):
            ...
            torchrl_wamopd.envs.randomize.UnsupportedRandomization: randomize factor 'object_color' is not supported for task 'DrawSVG-v1' (obs_mode='rgb'): it has no object the factor knows (tasks with one: ['PickCube-v1', 'PullCube-v1', 'PushCube-v1']); supported there: ['camera_pos', 'camera_rot', 'light_intensity', 'light_color', 'robot_qpos_noise']
        """
        ok = supported_factors(task, obs_mode=obs_mode)
        for f in self.factors:
            if f in ok:
                continue
            if f in _VISUAL and obs_mode != "rgb":
                why = "it changes only what the camera sees, and this env renders none"
            else:
                why = f"it has no object the factor knows (tasks with one: {sorted(OBJECT_TASKS)})"
            raise UnsupportedRandomization(
                f"randomize factor {f!r} is not supported for task {task!r} "
                f"(obs_mode={obs_mode!r}): {why}; supported there: {list(ok)}"
            )


@dataclass(frozen=True)
class UnitDraws:
    """The concrete perturbations of one scene seed (identity where a factor is off).

    Attributes:
        scene_seed: the scene seed they were drawn for.
        cameras: ``camera uid -> (position offset xyz [m], rotation rpy [rad])``.
        light_scales: the ambient light's scale, then each light's.
        light_tint: RGB multipliers of every light.
        qpos_noise: offsets of the arm joints' initial positions [rad].
        object_scale: the object's size factor.
        object_color_shift: added to the object's RGB colour.
    """

    scene_seed: int
    cameras: dict
    light_scales: tuple
    light_tint: tuple
    qpos_noise: tuple
    object_scale: float
    object_color_shift: tuple


def _rng(spec: RandomizeSpec, scene_seed: int, factor: str, sub: int = 0):
    return np.random.default_rng([_FORMAT, spec.seed, int(scene_seed), _STREAM[factor], sub])


def _uniform(spec, seed, factor, n, *, center=0.0, sub=0) -> tuple:
    v = getattr(spec, factor)
    if v == 0:
        return (float(center),) * n
    draws = _rng(spec, seed, factor, sub).uniform(center - v, center + v, size=n)
    return tuple(float(x) for x in draws)


def unit_draws(
    spec: RandomizeSpec,
    scene_seed: int,
    *,
    cameras: tuple[str, ...] = ("base_camera",),
    lights: int = 2,
    joints: int = 7,
) -> UnitDraws:
    """The draws of ``scene_seed`` under ``spec``: a function of the two seeds alone.

    Each factor (and each camera) draws from its own stream, so turning one factor on
    or off leaves the others' draws as they were; ``lights`` and ``joints`` only say how
    many values to draw (the first ``k`` of ``n`` are the ``k`` values).

    Examples:
        >>> spec = RandomizeSpec(camera_pos=0.05, seed=1)
        >>> a = unit_draws(spec, 1000000)
        >>> a == unit_draws(spec, 1000000), a == unit_draws(spec, 1000001)
        (True, False)
        >>> a.object_scale, a.qpos_noise[:2]
        (1.0, (0.0, 0.0))
    """
    seed = check_seed(scene_seed, "unit_draws scene_seed")
    cams = {
        uid: (
            _uniform(spec, seed, "camera_pos", 3, sub=zlib.crc32(uid.encode())),
            _uniform(spec, seed, "camera_rot", 3, sub=zlib.crc32(uid.encode())),
        )
        for uid in cameras
    }
    return UnitDraws(
        scene_seed=seed,
        cameras=cams,
        light_scales=_uniform(spec, seed, "light_intensity", 1 + lights, center=1.0),
        light_tint=_uniform(spec, seed, "light_color", 3, center=1.0),
        qpos_noise=_uniform(spec, seed, "robot_qpos_noise", joints),
        object_scale=_uniform(spec, seed, "object_scale", 1, center=1.0)[0],
        object_color_shift=_uniform(spec, seed, "object_color", 3),
    )


def _unit_seed(seed: Any) -> int:
    if isinstance(seed, (list, tuple, np.ndarray)) and len(seed) == 1:
        seed = seed[0]  # (ManiSkill takes a list of one seed too)
    if seed is None or isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(
            f"a randomised env resets on one named scene seed (reset(seed=S)): its scene's "
            f"draws come from that seed; got seed={seed!r}"
        )
    return check_seed(int(seed), "randomised reset seed")


class _Randomizer:
    """The hooks :func:`randomize_env` puts on one ManiSkill ``BaseEnv`` instance."""

    def __init__(self, base, spec: RandomizeSpec, task: str):
        import sapien

        self.base, self.spec, self.task = base, spec, task
        self._scene = any(f in _SCENE for f in spec.factors)
        self._built_for: int | None = None  # the scene seed whose draws the scene holds
        self._draws: UnitDraws | None = None
        # what the task builds unperturbed (read once: later builds hold perturbations)
        self._custom = copy.deepcopy(base._custom_sensor_configs or {})
        sensors = getattr(base, "_sensor_configs", None) or {}
        self._poses = {uid: cfg.pose.sp for uid, cfg in sensors.items()}
        self._object = OBJECT_TASKS.get(task)
        self._half = None if self._object is None else getattr(base, self._object[1])
        self._arm = self._arm_joints(base)
        self._light_type = sapien.render.RenderLightComponent
        self._orig = {k: getattr(base, k) for k in ("reset", "_after_reconfigure",
                                                    "_initialize_episode")}  # fmt: skip

    def _arm_joints(self, base):
        if "robot_qpos_noise" not in self.spec.factors:
            return None
        ctrl = getattr(base.agent, "controller", None)
        arm = getattr(ctrl, "controllers", {}).get("arm") if ctrl is not None else None
        if arm is None:
            raise UnsupportedRandomization(
                f"randomize factor 'robot_qpos_noise' is not supported for task {self.task!r}: "
                f"its robot {base.robot_uids!r} has no 'arm' controller to take the noise"
            )
        return arm.active_joint_indices.to(base.device)

    def install(self) -> None:
        base = self.base
        base.reset = self.reset
        base._after_reconfigure = self._after_reconfigure
        base._initialize_episode = self._initialize_episode
        base._wamopd_randomizer = self

    # ------------------------------------------------------------------ hooks
    def reset(self, seed=None, options=None):
        unit = _unit_seed(seed)
        options = dict(options or {})
        base = self.base
        self._draws = unit_draws(self.spec, unit, cameras=tuple(self._poses),
                                 lights=8, joints=0 if self._arm is None else len(self._arm))  # fmt: skip
        if self._scene and self._built_for != unit:
            options["reconfigure"] = True
        if self._scene and options.get("reconfigure", False):
            base._custom_sensor_configs = self._sensor_overrides(self._draws)
            if self._half is not None and "object_scale" in self.spec.factors:
                setattr(base, self._object[1], self._half * self._draws.object_scale)
        obs, info = self._orig["reset"](seed=seed, options=options)
        if info.get("reconfigure", False):
            self._built_for = unit
        return obs, info

    def _sensor_overrides(self, draws: UnitDraws) -> dict:
        import sapien
        from mani_skill.utils.structs import Pose
        from transforms3d.euler import euler2quat

        out = copy.deepcopy(self._custom)
        if not {"camera_pos", "camera_rot"} & set(self.spec.factors):
            return out
        for uid, pose in self._poses.items():
            dp, de = draws.cameras[uid]
            turned = sapien.Pose(q=pose.q) * sapien.Pose(q=euler2quat(*de))
            moved = sapien.Pose(np.asarray(pose.p) + np.asarray(dp), turned.q)
            out[uid] = {**out.get(uid, {}), "pose": Pose.create(moved)}
        return out

    def _after_reconfigure(self, options):
        self._orig["_after_reconfigure"](options)
        base, d, factors = self.base, self._draws, self.spec.factors
        if d is None or not base.scene.can_render():
            return
        if "light_intensity" in factors or "light_color" in factors:
            tint = np.asarray(d.light_tint)
            base.scene.set_ambient_light(list(np.asarray(base.scene.ambient_light) * tint
                                              * d.light_scales[0]))  # fmt: skip
            for sub in base.scene.sub_scenes:
                lights = [c for e in sub.entities for c in e.components
                          if isinstance(c, self._light_type)]  # fmt: skip
                for i, light in enumerate(lights):
                    scale = d.light_scales[1 + i] if 1 + i < len(d.light_scales) else 1.0
                    light.color = list(np.asarray(light.color) * tint * scale)
        if "object_color" in factors:
            import sapien

            for obj in getattr(base, self._object[0])._objs:
                body = obj.find_component_by_type(sapien.render.RenderBodyComponent)
                for shape in [] if body is None else body.render_shapes:
                    rgba = np.asarray(shape.material.base_color, dtype=np.float64)
                    rgba[:3] = np.clip(rgba[:3] + np.asarray(d.object_color_shift), 0.0, 1.0)
                    shape.material.base_color = rgba.tolist()

    def _initialize_episode(self, env_idx, options):
        self._orig["_initialize_episode"](env_idx, options)
        if self._arm is None or self._draws is None:
            return
        import torch

        robot = self.base.agent.robot
        qpos = robot.get_qpos().clone()
        noise = torch.as_tensor(self._draws.qpos_noise, dtype=qpos.dtype, device=qpos.device)
        limits = torch.as_tensor(robot.get_qlimits(), dtype=qpos.dtype, device=qpos.device)
        lo, hi = limits[..., self._arm, 0], limits[..., self._arm, 1]
        qpos[:, self._arm] = torch.minimum(torch.maximum(qpos[:, self._arm] + noise, lo), hi)
        robot.set_qpos(qpos)


def randomize_env(env: Any, spec: RandomizeSpec, *, task: str | None = None) -> RandomizeSpec:
    """Randomise the scenes of a built ManiSkill env (one scene, ``num_envs=1``) by ``spec``.

    Installs hooks on the env's ManiSkill ``BaseEnv`` instance (its ``reset``,
    ``_after_reconfigure`` and ``_initialize_episode``); from the next reset on, a reset
    on scene seed ``S`` builds the scene with the draws :func:`unit_draws` gives for
    ``S``. Calling it again with an equal spec does nothing.

    Args:
        env: a :class:`~torchrl_wamopd.envs.ManiSkillEnv` (transforms allowed), a gym
            ManiSkill env or its ``BaseEnv``.
        spec: the :class:`RandomizeSpec`.

    Keyword Args:
        task: the task id (default: the env's).

    Returns:
        ``spec``.

    Raises:
        TypeError: ``env`` wraps no ManiSkill env, or ``spec`` is no ``RandomizeSpec``.
        ValueError: several envs in one, or the env is randomised by another spec.
        UnsupportedRandomization: a factor the task cannot vary (names both).

    Examples:
        >>> from torchrl_wamopd.envs import ManiSkillEnv
        >>> env = ManiSkillEnv("PushCube-v1", obs_mode="state")
        >>> spec = randomize_env(env, RandomizeSpec(robot_qpos_noise=0.1, seed=0))
        >>> q0 = env.reset(seed=5)["proprio"]
        >>> bool((env.reset(seed=5)["proprio"] == q0).all())  # one scene seed, one scene
        True
        >>> env.close()
    """
    from torchrl_wamopd.envs.compat import maniskill_base

    if not isinstance(spec, RandomizeSpec):
        raise TypeError(f"randomize must be a RandomizeSpec, got {spec!r} ({type(spec).__name__})")
    base = maniskill_base(env)
    if base is None:
        raise TypeError(f"randomize needs a ManiSkill env, got {type(env).__name__}")
    if task is None:
        task = getattr(env, "task", None) or getattr(getattr(base, "spec", None), "id", None)
    done = getattr(base, "_wamopd_randomizer", None)
    if done is not None:
        if done.spec == spec:
            return spec
        raise ValueError(
            f"env of {task!r} is already randomised by RandomizeSpec({done.spec.describe()}), "
            f"not ({spec.describe()})"
        )
    if base.num_envs != 1:
        raise ValueError(f"randomize runs one scene per env (num_envs=1), got {base.num_envs}")
    spec.check_task(str(task), obs_mode="rgb" if base.scene.can_render() and
                    base.obs_mode == "rgb" else "state")  # fmt: skip
    _Randomizer(base, spec, str(task)).install()
    return spec
