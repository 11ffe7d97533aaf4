"""A TorchRL environment over ManiSkill3, with action chunks rendered once per chunk.

TorchRL's ``GymWrapper`` cannot wrap ManiSkill (its observations are already
batched torch tensors, pytorch/rl#2736). :class:`ManiSkillWrapper` talks to the
unwrapped ManiSkill ``BaseEnv`` directly: one TorchRL step runs ``H`` control
steps (``action_chunk=H``), evaluates success/reward after each, and computes
observations (one render in ``"rgb"`` mode) only once, at the end of the chunk.
"""

from __future__ import annotations

import difflib
import inspect
import math

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_wamopd.envs.tasks import NUMPY_READ, get_task_spec
from torchrl_wamopd.utils.checks import SEED_HIGH, check_bool, check_int, check_seed

__all__ = ["ManiSkillEnv", "ManiSkillWrapper", "check_task_assets", "SUPPORTED_OBS_MODES"]

SUPPORTED_OBS_MODES = ("state", "rgb")
_SEED_HIGH = 2**31 - 1


def _check_seed_tensor(seeds: torch.Tensor, name: str) -> None:
    bad = (seeds < 0) | (seeds >= SEED_HIGH)
    if bool(bad.any()):
        raise ValueError(f"{name} must be in [0, 2**32), got {seeds[bad].tolist()}")


def _registered_envs() -> dict:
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
        robot_uids: the robot, if not the task's default.

    Raises:
        KeyError: ``task`` is not a registered ManiSkill task.
        ValueError: an asset group the task or robot needs is missing.

    Examples:
        >>> check_task_assets("PickCube-v1")  # bundled assets: no error
    """
    registry = _registered_envs()
    if task not in registry:
        close = difflib.get_close_matches(task, registry.keys(), n=3)
        raise KeyError(f"unknown ManiSkill task {task!r}; did you mean one of {close}?")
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


def _auto_backends(obs_mode: str, num_envs: int, sim_backend: str, render_backend: str):
    cuda = torch.cuda.is_available()
    if sim_backend == "auto":
        sim_backend = "physx_cuda" if num_envs > 1 else "physx_cpu"
    if sim_backend in ("gpu", "cuda", "physx_cuda") and not cuda:
        raise ValueError(
            f"num_envs={num_envs} / sim_backend={sim_backend!r} needs CUDA (ManiSkill's GPU sim); "
            "on CPU use num_envs=1 and several processes (make_collector(num_workers=...))"
        )
    if render_backend == "auto":
        if obs_mode == "state":
            render_backend = "none"  # no Vulkan device needed without pixels
        else:
            render_backend = "gpu" if cuda else "cpu"
    return sim_backend, render_backend


class _Tally:
    """A wrapper's counters and, for the scalar path, its episode's latch, step count and d0."""

    __slots__ = ("render_count", "control_steps", "latched", "elapsed", "d0")

    def __init__(self):
        self.render_count = self.control_steps = self.elapsed = 0
        self.latched = False
        self.d0 = np.float32(1.0)


def _flat_leaves(state: dict, leaves: list) -> bool:
    for value in state.values():
        if isinstance(value, dict):
            if not _flat_leaves(value, leaves):
                return False
        elif isinstance(value, torch.Tensor):
            leaves.append(value[:, None] if value.ndim == 1 else value)
        else:
            return False  # numpy or Python values: left to ManiSkill's flattening
    return True


def _flat_state(state: dict) -> torch.Tensor | None:
    """ManiSkill's state dict as one ``[B, D]`` tensor (``None``: not all torch leaves).

    Same leaves, order and type promotion as ``mani_skill.utils.common.flatten_state_dict``
    (1-D leaves become columns), in one ``torch.cat``; the env checks the two
    are equal at its first state-mode reset before it relies on this.
    """
    leaves: list = []
    if not _flat_leaves(state, leaves) or not leaves:
        return None
    return torch.cat(leaves, dim=1)


class ManiSkillWrapper(EnvBase):
    """Wraps an already built ManiSkill3 env as a TorchRL env with action chunks.

    One TorchRL step executes ``action_chunk`` control actions. The reward is
    summed over the executed sub-steps, success is latched until the episode
    ends, a chunk stops executing once its episode ends, and observations
    (pixels included) are computed once per chunk.

    Args:
        env: a ManiSkill env (``gym.make(...)`` result or its ``.unwrapped``),
            built with ``obs_mode`` ``"state"`` or ``"rgb"``.

    Keyword Args:
        action_chunk (int): control actions per TorchRL step, ``H``. ``"action"``
            is ``[B, H, A]`` for ``H > 1`` and ``[B, A]`` for ``H = 1``.
        relative_actions (bool): only with ``control_mode="pd_joint_pos"``: arm
            targets are given relative to the arm joint positions at the start of
            the chunk, the gripper stays absolute. The recommended WAM convention.
        max_episode_steps (int, optional): control steps before truncation;
            defaults to the task's registered limit.
        camera (str, optional): sensor whose rgb is ``"pixels"`` (default: first).
        task (str, optional): task id for the task registry (default: env's spec id).
        device: TorchRL device (default: the ManiSkill device).
        task_info (bool): output ``"task_cond"`` and ``("info", "progress")``
            (default). ``False`` leaves both out of the specs and the outputs,
            for users who need neither (e.g. state-based RL); it saves their
            per-step reads (about 2 pp of a single-step CPU state roll-out).

    Examples:
        >>> import gymnasium as gym
        >>> import mani_skill.envs
        >>> from torchrl_wamopd.envs import ManiSkillWrapper
        >>> base = gym.make("PushCube-v1", obs_mode="state", render_backend="none")
        >>> env = ManiSkillWrapper(base, action_chunk=4)
        >>> env.action_spec.shape
        torch.Size([1, 4, 8])
        >>> env.close()
    """

    def __init__(
        self,
        env,
        *,
        action_chunk: int = 1,
        relative_actions: bool = False,
        max_episode_steps: int | None = None,
        camera: str | None = None,
        task: str | None = None,
        device=None,
        task_info: bool = True,
    ):
        base = env.unwrapped
        if task is None:
            spec = getattr(base, "spec", None) or getattr(env, "spec", None)
            task = getattr(spec, "id", None) or type(base).__name__
        if max_episode_steps is None:
            spec = getattr(env, "spec", None)
            max_episode_steps = getattr(spec, "max_episode_steps", None)
            if max_episode_steps is None:
                max_episode_steps = getattr(_registered_envs().get(task), "max_episode_steps", None)
        if not isinstance(action_chunk, int) or action_chunk < 1:
            raise ValueError(f"action_chunk must be a positive int, got {action_chunk!r}")
        limit = get_task_spec(task).max_control_steps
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
        ms_device = torch.device(str(base.device))
        super().__init__(
            device=ms_device if device is None else device, batch_size=torch.Size([base.num_envs])
        )
        self._env = env
        self._base = base
        self.task = task
        self.obs_mode = obs_mode
        self.action_chunk = action_chunk
        self.relative_actions = relative_actions
        self.max_episode_steps = max_episode_steps
        self.num_envs = base.num_envs
        self._ms_device = ms_device
        self.task_info = bool(task_info)
        self._task_spec = get_task_spec(task)
        # One env on the CPU sim: the per-step bookkeeping (latch, done flags,
        # reward sum, progress) runs on Python scalars, see ``_step_single``, and
        # task_cond / progress are read as numpy arrays (see ``tasks.NUMPY_READ``).
        self._scalar_path = self.num_envs == 1 and not base.gpu_sim_enabled
        self._numpy_task = self._scalar_path and self._task_spec.any_array
        # counters and scalar episode state, outside ``nn.Module.__setattr__``
        # (EnvBase is a Module: each attribute write on it costs a few checks)
        self._tally = _Tally()

        if obs_mode == "rgb":
            sensors = list(base.scene.sensors)
            if camera is None:
                camera = sensors[0]
            elif camera not in sensors:
                raise ValueError(f"unknown camera {camera!r}; task {task!r} has {sensors}")
        self.camera = camera

        controller = base.agent.controller
        self._arm_slice = None
        self._arm_joints = None
        if relative_actions:
            start, end = controller.action_mapping["arm"]
            self._arm_slice = slice(start, end)
            self._arm_joints = controller.controllers["arm"].active_joint_indices.to(ms_device)

        self._seed_rng = np.random.default_rng()
        self._success = torch.zeros(self.num_envs, dtype=torch.bool, device=ms_device)
        self._d0 = torch.ones(self.num_envs, device=ms_device)
        self._one = torch.ones(self.num_envs, device=ms_device)
        # width of the proprio at the head of the flat state obs (None: read the robot)
        self._proprio_in_state = None
        # state mode: whether ``_flat_state`` was checked equal to ManiSkill's flattening
        self._fast_flatten = False
        self._zero_cond = torch.zeros(
            self.num_envs, self._task_spec.task_cond_dim, device=ms_device
        )
        self._scene_seed = torch.zeros(self.num_envs, dtype=torch.int64, device=ms_device)
        self._false = torch.zeros(self.num_envs, dtype=torch.bool, device=ms_device)
        self._obs_key = "pixels" if obs_mode == "rgb" else "observation"
        self._rand_cache = None
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        base, B, H = self._base, self.num_envs, self.action_chunk
        space = base.single_action_space
        low = torch.as_tensor(space.low, dtype=torch.float32)
        high = torch.as_tensor(space.high, dtype=torch.float32)
        if self.relative_actions:
            span = high[self._arm_slice] - low[self._arm_slice]
            low, high = low.clone(), high.clone()
            low[self._arm_slice], high[self._arm_slice] = -span, span
        self._act_dim = A = low.numel()
        self._abs_low = torch.as_tensor(space.low, dtype=torch.float32, device=self._ms_device)
        self._abs_high = torch.as_tensor(space.high, dtype=torch.float32, device=self._ms_device)
        shape = (B, H, A) if H > 1 else (B, A)
        self._action_shape = torch.Size(shape)
        self.action_spec = Bounded(
            low=low.expand(shape).clone(),
            high=high.expand(shape).clone(),
            shape=shape,
            dtype=torch.float32,
            device=self.device,
        )
        qpos = base.agent.robot.get_qpos()
        self._proprio_dim = P = 2 * qpos.shape[-1]
        info = {"success": Categorical(2, shape=(B, 1), dtype=torch.bool, device=self.device)}
        obs = {
            "proprio": Unbounded(shape=(B, P), dtype=torch.float32, device=self.device),
            "scene_seed": Unbounded(shape=(B,), dtype=torch.int64, device=self.device),
        }
        if self.task_info:
            obs["task_cond"] = Unbounded(
                shape=(B, self._task_spec.task_cond_dim), dtype=torch.float32, device=self.device
            )
            info["progress"] = Unbounded(shape=(B, 1), dtype=torch.float32, device=self.device)
        obs["info"] = Composite(info, shape=(B,), device=self.device)
        if self.obs_mode == "state":
            D = int(np.prod(base.single_observation_space.shape))
            obs["observation"] = Unbounded(shape=(B, D), dtype=torch.float32, device=self.device)
        else:
            cam = base.scene.sensors[self.camera].config
            obs["pixels"] = Bounded(
                low=0,
                high=255,
                shape=(B, cam.height, cam.width, 3),
                dtype=torch.uint8,
                device=self.device,
            )
        self.observation_spec = Composite(obs, shape=(B,), device=self.device)
        self.reward_spec = Unbounded(shape=(B, 1), dtype=torch.float32, device=self.device)
        done = Categorical(2, shape=(B, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=done.clone(),
            terminated=done.clone(),
            truncated=done.clone(),
            shape=(B,),
            device=self.device,
        )

    @property
    def render_count(self) -> int:
        """Sensor renders done by this env (resets included); settable, e.g. to 0."""
        return self._tally.render_count

    @render_count.setter
    def render_count(self, value: int) -> None:
        self._tally.render_count = value

    @property
    def control_steps(self) -> int:
        """Control steps executed by this env (sub-steps of chunks); settable, e.g. to 0."""
        return self._tally.control_steps

    @control_steps.setter
    def control_steps(self, value: int) -> None:
        self._tally.control_steps = value

    @property
    def proprio_dim(self) -> int:
        """Width P of ``"proprio"`` (robot qpos and qvel)."""
        return self._proprio_dim

    @property
    def action_dim(self) -> int:
        """Width A of one control action."""
        return self._act_dim

    @property
    def unwrapped(self):
        """The underlying ManiSkill ``BaseEnv``."""
        return self._base

    # --------------------------------------------------------------- helpers
    # The per-step path below is written for a ~2 ms ManiSkill CPU step: every
    # torch op or TensorDict construction costs microseconds, so the work that
    # can be done once lives in ``__init__`` / ``_reset``.
    def _observation(self, info: dict, obs=None, *, verify: bool = False) -> dict:
        """The observation entries: obs key, ``"proprio"``, ``"task_cond"``, ``"scene_seed"``.

        ``obs``: what ManiSkill already computed (its reset renders once).
        ``verify`` (state-mode resets): check the two shortcuts below against
        ManiSkill (the flattening, until it has held once) and the robot (the
        proprio, at every reset), and use each only where it holds.
        """
        base = self._base
        if obs is None:
            if self.obs_mode == "rgb":
                obs = base.get_obs(info)
                self._tally.render_count += 1
            else:
                obs = _flat_state(base._get_obs_state_dict(info)) if self._fast_flatten else None
                if obs is None:
                    obs = base.get_obs(info)
        if self.obs_mode == "rgb":
            obs = obs["sensor_data"][self.camera]["rgb"]
        elif verify and not self._fast_flatten:
            # ManiSkill flattens its state dict in two nested ``hstack`` passes;
            # one ``cat`` over the same leaves gives the same tensor for less.
            # (Checked at the first reset: a task's state dict keeps its layout.)
            raw = base._get_obs_state_dict(info)
            fast = _flat_state(raw)
            self._fast_flatten = (
                fast is not None and fast.dtype == obs.dtype and torch.equal(fast, obs)
            )
        # ManiSkill's flat state starts with the agent's qpos and qvel: a copy of that
        # slice is the proprio (checked against the robot at every state-mode reset;
        # the width stays None in rgb mode and when the check fails).
        width = None if verify else self._proprio_in_state
        if width is not None:
            proprio = obs[:, :width].clone()
        else:
            robot = base.agent.robot
            proprio = torch.cat([robot.get_qpos(), robot.get_qvel()], dim=-1)
            if verify:
                width = proprio.shape[-1]
                same = obs.shape[-1] >= width and torch.equal(obs[:, :width], proprio)
                self._proprio_in_state = width if same else None
        data = {self._obs_key: obs, "proprio": proprio, "scene_seed": self._scene_seed.clone()}
        if self.task_info:
            data["task_cond"] = self._read_cond()
        return data

    def _observe(self, info: dict, obs=None, *, verify: bool = False) -> dict:
        # the batched path: observation entries plus a tensor ("info") sub-dict
        data = self._observation(info, obs, verify=verify)
        # clone: the latch is updated in place, and stored transitions must keep their value
        info_data = {"success": self._success.unsqueeze(-1).clone()}
        if self.task_info:
            distance = self._task_spec.distance
            if distance is not None:
                # 1 - d / d0, clamped to [0, 1]
                prog = torch.addcdiv(
                    self._one, distance(self._base, data["task_cond"]), self._d0, value=-1.0
                )
                prog = prog.clamp_(0.0, 1.0)
            else:
                prog = torch.full((self.num_envs,), float("nan"), device=self._ms_device)
            info_data["progress"] = prog.unsqueeze(-1)
        data["info"] = TensorDict._new_unsafe(
            info_data, batch_size=self.batch_size, device=self._ms_device
        )
        return data

    def _read_cond(self) -> torch.Tensor:
        # read every step: a goal moved inside an episode must show at once
        read = self._task_spec.task_cond
        if read is None:
            return self._zero_cond.clone()
        if self._numpy_task:
            return torch.from_numpy(read(self._base, read=NUMPY_READ))
        cond = read(self._base)
        return cond if cond.dtype is torch.float32 else cond.to(torch.float32)

    def _to_td(self, data: dict) -> TensorDictBase:
        # Every entry is built above on the ManiSkill device with batch size [B]
        # and the spec's shape, so the unchecked constructor is safe here.
        td = TensorDict._new_unsafe(
            data, batch_size=self.batch_size, device=self._ms_device, nested=False
        )
        device = self.device  # (``env.to(device)`` may change it)
        if device != self._ms_device:
            td = td.to(device)
        return td

    def _check_action(self, action) -> torch.Tensor:
        if not isinstance(action, torch.Tensor):
            raise TypeError(f"'action' must be a torch.Tensor, got {type(action).__name__}")
        if not action.is_floating_point():
            raise TypeError(f"'action' must be a floating-point tensor, got dtype {action.dtype}")
        expected = self._action_shape
        if action.shape != expected:
            raise ValueError(
                f"'action' has shape {tuple(action.shape)}, expected {tuple(expected)} "
                f"(batch {self.num_envs}, chunk {self.action_chunk}, action dim {self._act_dim})"
            )
        # A NaN or inf makes the sum non-finite; a non-finite sum of finite
        # entries (overflow) is told apart by the exact test.
        if not math.isfinite(action.sum().item()) and not bool(torch.isfinite(action).all()):
            raise ValueError("'action' contains NaN or inf")
        if action.dtype is not torch.float32 or action.device != self._ms_device:
            action = action.to(device=self._ms_device, dtype=torch.float32)
        return action

    # ------------------------------------------------------------ EnvBase API
    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            seed = check_seed(seed, f"{type(self).__name__} seed")
        self._seed_rng = np.random.default_rng(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, *, seed=None, **kwargs):
        base, B = self._base, self.num_envs
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(B).to(self._ms_device)
        idx = (
            torch.arange(B, device=self._ms_device) if mask is None else mask.nonzero().squeeze(-1)
        )
        # Scene seeds: explicit ones (kwarg > "scene_seed" entry) or drawn from the
        # env's own generator, so every episode can be replayed from its seed.
        if seed is not None:
            if isinstance(seed, (bool, float, str)):
                raise TypeError(f"reset seed must be an int or a list of ints, got {seed!r}")
            for s in [seed] if isinstance(seed, int) else []:
                check_seed(s, "reset seed")  # before torch's int64 cast can overflow
            seeds = torch.as_tensor(seed, dtype=torch.int64).reshape(-1)
            if seeds.numel() == 1:
                seeds = seeds + torch.arange(B)  # env i of a batch gets seed + i
            if seeds.numel() != B:
                raise ValueError(f"reset seed has {seeds.numel()} entries, expected 1 or {B}")
            _check_seed_tensor(seeds, "reset seed")
        elif tensordict is not None and "scene_seed" in tensordict.keys():
            seeds = tensordict.get("scene_seed").reshape(B).to(torch.int64)
            _check_seed_tensor(seeds, "'scene_seed'")
        else:
            seeds = torch.as_tensor(
                self._seed_rng.integers(0, _SEED_HIGH, size=B), dtype=torch.int64
            )
        new = self._scene_seed.clone()
        new[idx] = seeds.to(self._ms_device)[idx]
        if B == 1:
            obs, info = base.reset(seed=int(new[0]))
        else:
            obs, info = base.reset(seed=new.tolist(), options={"env_idx": idx})
        self._scene_seed = new
        self._success[idx] = False
        spec = self._task_spec
        if spec.distance is not None and self.task_info:
            self._d0[idx] = spec.distance(base, self._read_cond())[idx].clamp_min(1e-6)
        if self._scalar_path:
            tally = self._tally
            tally.latched = False
            tally.elapsed = int(base.elapsed_steps.reshape(-1)[0])
            tally.d0 = np.float32(self._d0[0].item())
        if self.obs_mode == "rgb":
            self._tally.render_count += 1  # base.reset rendered once
        data = self._observe(info, obs, verify=self.obs_mode == "state")
        false = torch.zeros(B, 1, dtype=torch.bool, device=self._ms_device)
        data.update(done=false, terminated=false.clone(), truncated=false.clone())
        return self._to_td(data)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        base, H = self._base, self.action_chunk
        actions = self._check_action(tensordict.get("action"))
        # ``actions``: [B, A] for H = 1, [B, H, A] otherwise
        if self.relative_actions:
            start_q = base.agent.robot.get_qpos()[:, self._arm_joints]
            actions = actions.clone()
            actions[..., self._arm_slice] += start_q if H == 1 else start_q.unsqueeze(1)
        if self._scalar_path:
            return self._step_single(actions)
        # Sub-step 0: every env of the batch is active, nothing to mask.
        first = actions if H == 1 else actions[:, 0]
        held, info, reward, success, terminated, truncated, done = self._control_step(first)
        self._success.bitwise_or_(success)  # (in place: no Module attribute write)
        for h in range(1, H):
            if bool(done.all()):
                break  # every episode of the batch ended inside the chunk
            active = ~done
            a = actions[:, h]
            if self.num_envs > 1 and bool(done.any()):
                # Finished envs of a batched sim hold their last action.
                a = torch.where(active.unsqueeze(-1), a, held)
            held, info, r, success, term, trunc, _ = self._control_step(a)
            reward = reward + torch.where(active, r, 0.0)
            self._success.bitwise_or_(success & active)
            terminated = terminated | (term & active)
            truncated = truncated | (trunc & active & ~terminated)
            done = terminated | truncated
        data = self._observe(info)
        data["reward"] = reward.unsqueeze(-1)
        data["terminated"] = terminated.unsqueeze(-1)
        data["truncated"] = truncated.unsqueeze(-1)
        data["done"] = done.unsqueeze(-1)
        return self._to_td(data)

    def _step_single(self, actions: torch.Tensor) -> TensorDictBase:
        """``_step`` for one env on the CPU sim, with the same outputs bit for bit.

        The batched path spends about ten small tensor ops per control step on
        masks, latches and done flags. With one env these are Python scalars, and
        the output's flags and floats are each built by one tensor call (views
        into it, fresh every step), which is what brings a single-step state
        roll-out close to a raw ManiSkill loop (``benchmarks/env_throughput.py``).
        """
        base, H, limit, tally = self._base, self.action_chunk, self.max_episode_steps, self._tally
        reward = np.float32(0.0)
        latched, terminated, truncated = tally.latched, False, False
        for h in range(H):
            _, info, r = self._sim_step(actions if H == 1 else actions[:, h])
            tally.elapsed += 1
            # float32 sums, as the batched path adds float32 tensors
            reward += np.float32(r.item())
            success, fail = info.get("success"), info.get("fail")
            success = success is not None and bool(success)
            latched = latched or success
            terminated = success or (fail is not None and bool(fail))
            if terminated:
                break  # the episode ended inside the chunk: the rest is not executed
            if limit is not None and tally.elapsed >= limit:
                truncated = True
                break
        tally.latched = latched
        data = self._observation(info)
        distance = self._task_spec.distance if self.task_info else None
        if distance is not None:
            if self._numpy_task:  # (a numpy view of the fresh task_cond tensor)
                d = np.float32(distance(base, data["task_cond"].numpy(), read=NUMPY_READ)[0])
            else:
                d = np.float32(distance(base, data["task_cond"]).item())
            # 1 - d / d0 in float32, clamped to [0, 1] (NaN stays NaN, as in clamp_)
            prog = np.float32(1.0) - d / tally.d0
            prog = prog if prog != prog else min(max(prog, np.float32(0.0)), np.float32(1.0))
        else:
            prog = float("nan")
        done = terminated or truncated
        # numpy builds these small arrays faster than ``torch.tensor`` parses lists
        flags = torch.from_numpy(np.array([done, terminated, truncated, latched]).reshape(4, 1, 1))
        data["done"], data["terminated"], data["truncated"], success_t = flags.unbind(0)
        if self.task_info:
            floats = torch.from_numpy(np.array([reward, prog], dtype=np.float32).reshape(2, 1, 1))
            data["reward"], progress_t = floats.unbind(0)
            info_data = {"success": success_t, "progress": progress_t}
        else:
            data["reward"] = torch.from_numpy(np.array([[reward]], dtype=np.float32))
            info_data = {"success": success_t}
        data["info"] = TensorDict._new_unsafe(
            info_data, batch_size=self.batch_size, device=self._ms_device, nested=False
        )
        return self._to_td(data)

    def _sim_step(self, action: torch.Tensor):
        """ManiSkill's own control step, less its observation: ``(action, info, reward)``."""
        base = self._base
        action = base._step_action(action.clamp(self._abs_low, self._abs_high))
        base._elapsed_steps += 1
        self._tally.control_steps += 1
        info = base.get_info()
        return action, info, base.get_reward(obs=None, action=action, info=info)

    def _control_step(self, action: torch.Tensor):
        """One ManiSkill control step: ``(action, info, reward, success, terminated, truncated, done)``.

        ``success`` is this step's (not latched); ``truncated`` excludes ``terminated``.
        """
        base = self._base
        action, info, reward = self._sim_step(action)
        if reward.dtype is not torch.float32:
            reward = reward.to(torch.float32)
        success, fail = info.get("success"), info.get("fail")
        # (fresh tensors: they end up in the output, which its users may modify)
        if success is None:
            success = self._false
            terminated = torch.zeros_like(self._false) if fail is None else fail.clone()
        else:
            terminated = success.clone() if fail is None else success | fail
        if self.max_episode_steps is None:
            done, truncated = terminated.clone(), torch.zeros_like(terminated)
        else:
            done = terminated | (base.elapsed_steps >= self.max_episode_steps)
            truncated = done ^ terminated  # done and not terminated
        return action, info, reward, success, terminated, truncated, done

    def _step_proc_data(self, next_tensordict_out):
        # ``_step`` writes the reward and every done key with their spec shapes
        # and dtypes, which is what EnvBase's version reshapes / completes, so it
        # is only needed for its optional type checks.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def rand_action(self, tensordict: TensorDictBase | None = None):
        """A uniform random action in the action spec's bounds (``EnvBase.rand_action``).

        Samples as ``Bounded.rand`` does (same distribution, same draws from the
        global torch generator), without its per-call spec overhead.
        """
        spec = self.input_spec["full_action_spec"]
        cache = self._rand_cache
        # a locked spec is replaced, never changed in place: its identity keys the cache
        if cache is None or cache[0] is not spec or not self.is_spec_locked:
            leaf = spec.get("action", None) if len(spec.keys()) == 1 else None
            if not isinstance(leaf, Bounded) or not leaf.dtype.is_floating_point:
                return super().rand_action(tensordict)
            low, high = leaf.space.low, leaf.space.high
            cache = (spec, low, high, high - low, leaf.shape, leaf.dtype, leaf.device)
            self._rand_cache = cache
        _, low, high, span, shape, dtype, device = cache
        action = torch.rand(shape, dtype=dtype, device=device).mul_(span).add_(low)
        action.clamp_(low, high)
        if tensordict is None:
            return TensorDict._new_unsafe(
                {"action": action}, batch_size=self.batch_size, device=self.device
            )
        tensordict.set("action", action)
        return tensordict

    def close(self, *, raise_if_closed: bool = True):
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()
            self._env = None
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # older EnvBase.close signature
            super().close()


class ManiSkillEnv(ManiSkillWrapper):
    """A ManiSkill3 task as a TorchRL env (``batch_size=[num_envs]``).

    Builds the ManiSkill env (CPU sim for one env, GPU sim for many when CUDA
    is present) and wraps it with :class:`ManiSkillWrapper`.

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
        num_envs (int): parallel envs (``> 1`` needs CUDA).
        max_episode_steps (int, optional): control-step limit (default: the task's).
        sim_backend (str): ``"auto"`` (``physx_cpu`` for one env, ``physx_cuda`` for many).
        render_backend (str): ``"auto"`` (none for state, ``"gpu"`` with CUDA, else ``"cpu"``).
        device: TorchRL device (default: the ManiSkill device).
        camera (str, optional): sensor for ``"pixels"`` (default: the task's first).
        camera_fov (float, optional): ``"rgb"`` mode: vertical field of view of the
            cameras in radians (default: the task's; PickCube's is pi/2). A narrower
            view from the same pose puts more pixels on the workspace: at 64 px and
            fov 1.0 PickCube's 4 cm cube spans about 4 px instead of 2.
        seed (int, optional): seeds the generator that draws scene seeds
            when a reset does not name one (same as :meth:`set_seed`).
        task_info (bool): see :class:`ManiSkillWrapper` (``False``: no
            ``"task_cond"`` and no ``("info", "progress")``).
        **maniskill_kwargs: passed on to ``gym.make``.

    Raises:
        KeyError: unknown task id.
        ValueError: unsupported ``obs_mode`` or control mode, missing assets,
            ``num_envs > 1`` without CUDA.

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
        **maniskill_kwargs,
    ):
        import gymnasium as gym

        if not isinstance(task, str) or not task:
            raise TypeError(f"ManiSkillEnv task must be a task id (str), got {task!r}")
        if obs_mode not in SUPPORTED_OBS_MODES:
            raise ValueError(
                f"unsupported obs_mode {obs_mode!r}; ManiSkillEnv supports {SUPPORTED_OBS_MODES}"
            )
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        # checked before gym.make, which takes seconds and fails deep inside ManiSkill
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
            seed = check_seed(seed, "ManiSkillEnv seed")
        check_task_assets(task, robot_uids=maniskill_kwargs.get("robot_uids"))
        if relative_actions and control_mode is None:
            control_mode = "pd_joint_pos"
        sim_backend, render_backend = _auto_backends(
            obs_mode, num_envs, sim_backend, render_backend
        )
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
        try:
            env = gym.make(task, **kwargs)
        except AssertionError as err:
            if control_mode is not None and "control_mode" not in maniskill_kwargs:
                if "supported modes" in str(err) or control_mode in str(err):
                    raise ValueError(
                        f"unsupported control_mode {control_mode!r} for {task!r}: {err}"
                    ) from err
            raise
        self.image_size = image_size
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
        if seed is not None:
            self.set_seed(seed)
