"""A TorchRL environment over ManiSkill3, with action chunks rendered once per chunk.

TorchRL's ``GymWrapper`` cannot wrap ManiSkill (its observations are already
batched torch tensors, pytorch/rl#2736). :class:`ManiSkillWrapper` talks to the
unwrapped ManiSkill ``BaseEnv`` directly: one TorchRL step runs ``H`` control
steps (``action_chunk=H``), evaluates success/reward after each, and computes
observations (one render in ``"rgb"`` mode) only once, at the end of the chunk.
One step path serves one CPU env and a batch of GPU envs alike.

The ManiSkill private members this needs are in :mod:`~torchrl_wamopd.envs.compat`,
the specs in :mod:`~torchrl_wamopd.envs.specs`, the checks before building in
:mod:`~torchrl_wamopd.envs.build`, those of the wrapper's own arguments in
:mod:`~torchrl_wamopd.envs.wrapper_args`.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded
from torchrl.envs import EnvBase

from torchrl_wamopd.envs import compat
from torchrl_wamopd.envs.specs import check_action, flat_state, make_specs, misuse, reset_seeds
from torchrl_wamopd.envs.wrapper_args import resolve_wrapper_args
from torchrl_wamopd.utils.checks import check_int, check_seed

__all__ = ["ManiSkillWrapper"]


def _ordinal(device) -> torch.device:
    """``device`` with its index: tensors made on ``"cuda"`` live on ``"cuda:<current>"``."""
    device = torch.device(device)
    if device.type == "cuda" and device.index is None:
        return torch.device("cuda", torch.cuda.current_device())
    return device


class _Tally:
    """A wrapper's counters and state (0 new, 1 reset, 2 closed), outside ``nn.Module``."""

    __slots__ = ("render_count", "control_steps", "state")

    def __init__(self):
        self.render_count = self.control_steps = self.state = 0


class ManiSkillWrapper(EnvBase):
    """Wraps an already built ManiSkill3 env as a TorchRL env with action chunks.

    One TorchRL step executes ``action_chunk`` control actions. The reward is
    summed over the executed sub-steps, success is latched until the episode
    ends, a chunk stops executing once its episode ends (in a batch, finished
    envs hold their last action until all have ended or the chunk is done), and
    observations (pixels included) are computed once per chunk.

    Args:
        env: a ManiSkill env (``gym.make(...)`` result or its ``.unwrapped``),
            built with ``obs_mode`` ``"state"`` or ``"rgb"``, on either sim.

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
            per-step reads.

    Examples:
        >>> import gymnasium as gym
        >>> import mani_skill.envs
        >>> from torchrl_wamopd.envs import ManiSkillWrapper
        >>> base = gym.make("PushCube-v1", obs_mode="state", render_backend="none")
        >>> env = ManiSkillWrapper(base, action_chunk=4)
        >>> env.action_spec.shape, env.pairing_config()["sim_backend"]
        (torch.Size([1, 4, 8]), 'physx_cpu')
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
        task, max_episode_steps, task_spec = resolve_wrapper_args(
            env, base, action_chunk=action_chunk, relative_actions=relative_actions,
            max_episode_steps=max_episode_steps, task=task,
        )  # fmt: skip
        obs_mode = base.obs_mode
        ms_device = _ordinal(base.device)  # (ManiSkill's GPU device is "cuda", no index)
        device = None if device is None else _ordinal(device)  # as EnvBase makes it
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
        self.num_envs = B = base.num_envs
        self.sim_backend = base.backend.sim_backend
        self._ms_device = ms_device
        self.task_info = bool(task_info)
        self._task_spec = task_spec
        self._tally = _Tally()

        if obs_mode == "rgb":
            compat.hold_render_device(base)  # the next rgb env starts in 0.5 s, not 10
            sensors = list(base.scene.sensors)
            if camera is None:
                camera = sensors[0]
            elif camera not in sensors:
                raise ValueError(f"unknown camera {camera!r}; task {task!r} has {sensors}")
        self.camera = camera

        self._arm_slice = self._arm_joints = None
        if relative_actions:
            controller = base.agent.controller
            start, end = controller.action_mapping["arm"]
            self._arm_slice = slice(start, end)
            self._arm_joints = controller.controllers["arm"].active_joint_indices.to(ms_device)

        self._seed_rng = np.random.default_rng()
        # per-env episode state, updated in place (no Module attribute write per step)
        self._success = torch.zeros(B, dtype=torch.bool, device=ms_device)  # the latch
        self._d0 = torch.ones(B, device=ms_device)  # distance at reset (progress)
        self._one = torch.ones(B, device=ms_device)
        self._false = torch.zeros(B, dtype=torch.bool, device=ms_device)
        self._scene_seed = torch.zeros(B, dtype=torch.int64, device=ms_device)
        self._zero_cond = torch.zeros(B, task_spec.task_cond_dim, device=ms_device)
        # width of the proprio at the head of the flat state obs (None: read the robot)
        self._proprio_in_state = None
        # state mode: whether ``flat_state`` was checked equal to ManiSkill's flattening
        self._fast_flatten = False
        self._obs_key = "pixels" if obs_mode == "rgb" else "observation"
        self._rand_cache = None
        specs = make_specs(
            base,
            action_chunk=action_chunk,
            arm_slice=self._arm_slice,
            camera=camera,
            task_info=self.task_info,
            task_cond_dim=task_spec.task_cond_dim,
            device=self.device,
        )
        self.action_spec = specs["action"]
        self.observation_spec = specs["observation"]
        self.reward_spec = specs["reward"]
        self.done_spec = specs["done"]
        self._proprio_dim = specs["proprio_dim"]
        self._action_shape = self.action_spec.shape
        self._act_dim = self._action_shape[-1]
        space = base.single_action_space
        self._abs_low = torch.as_tensor(space.low, dtype=torch.float32, device=ms_device)
        self._abs_high = torch.as_tensor(space.high, dtype=torch.float32, device=ms_device)

    # ------------------------------------------------------------- properties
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
    def arm_slice(self) -> slice | None:
        """The arm's entries of one action with ``relative_actions`` (else ``None``)."""
        return self._arm_slice

    @property
    def arm_joints(self) -> torch.Tensor | None:
        """Indices of the arm joints in ``qpos`` with ``relative_actions`` (else ``None``)."""
        return self._arm_joints

    @property
    def unwrapped(self):
        """The underlying ManiSkill ``BaseEnv``."""
        return self._base

    def pairing_config(self) -> dict:
        """What, besides scene seeds and actions, fixes this env's episodes.

        ManiSkill's GPU physics is deterministic only for a fixed batch, and on the
        GPU sim a reset draws the initial states of all envs it resets from one torch
        generator seeded with the batch's first episode seed: an env's scene depends
        on ``num_envs`` and on the seeds of its batch, not on its own seed alone. A
        paired comparison must hold every entry equal.

        Examples:
            >>> from torchrl_wamopd.envs import ManiSkillEnv
            >>> env = ManiSkillEnv("PushCube-v1")
            >>> cfg = env.pairing_config()
            >>> cfg["sim_backend"], cfg["num_envs"], cfg["action_chunk"]
            ('physx_cpu', 1, 1)
            >>> env.close()
        """
        return {
            "task": self.task,
            "sim_backend": self.sim_backend,
            "num_envs": self.num_envs,
            "obs_mode": self.obs_mode,
            "control_mode": self._base.control_mode,
            "action_chunk": self.action_chunk,
            "max_episode_steps": self.max_episode_steps,
            "mani_skill": compat.maniskill_version(),
        }

    # --------------------------------------------------------------- helpers
    # The per-step path below is written for a ~2 ms ManiSkill CPU step: every
    # torch op or TensorDict construction costs microseconds, so the work that
    # can be done once lives in ``__init__`` / ``_reset``.
    def _observe(self, info: dict, obs=None, *, verify: bool = False) -> dict:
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
                fast = self._fast_flatten
                obs = flat_state(compat.obs_state_dict(base, info)) if fast else None
                if obs is None:
                    obs = base.get_obs(info)
        if self.obs_mode == "rgb":
            obs = obs["sensor_data"][self.camera]["rgb"]
        elif verify and not self._fast_flatten:
            # ManiSkill flattens its state dict in two nested ``hstack`` passes;
            # one ``cat`` over the same leaves gives the same tensor for less.
            # (Checked at the first reset: a task's state dict keeps its layout.)
            fast = flat_state(compat.obs_state_dict(base, info))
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

    def _read_cond(self) -> torch.Tensor:
        # read every step: a goal moved inside an episode must show at once
        read = self._task_spec.task_cond
        if read is None:
            return self._zero_cond.clone()
        cond = read(self._base)
        return cond if cond.dtype is torch.float32 else cond.to(torch.float32)

    def _info(self, data: dict, success: torch.Tensor) -> TensorDictBase:
        """The ``"info"`` entry: ``success`` ``[B, 1]`` (fresh) and the progress."""
        info = {"success": success}
        if self.task_info:
            distance = self._task_spec.distance
            if distance is not None:
                d = distance(self._base, data["task_cond"])
                # 1 - d / d0, clamped to [0, 1] (NaN stays NaN)
                prog = torch.addcdiv(self._one, d, self._d0, value=-1.0).clamp_(0.0, 1.0)
            else:
                prog = torch.full((self.num_envs,), float("nan"), device=self._ms_device)
            info["progress"] = prog.unsqueeze(-1)
        return TensorDict._new_unsafe(
            info, batch_size=self.batch_size, device=self._ms_device, nested=False
        )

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

    def _control_step(self, action: torch.Tensor):
        """One control step (of a clamped action): ``(action, info, reward, success, terminated, done)``.

        All of this step's alone (``success`` is not latched); ``done`` is
        ``terminated`` or at the step limit. The flags may be ManiSkill's own tensors
        or shared ones: the caller writes only copies of them into the output.
        """
        base = self._base
        action = compat.control_step(base, action)
        self._tally.control_steps += 1
        info = base.get_info()
        reward = base.get_reward(obs=None, action=action, info=info)
        if reward.dtype is not torch.float32:
            reward = reward.to(torch.float32)
        success, fail = info.get("success"), info.get("fail")
        if success is None:
            success = self._false
            terminated = self._false if fail is None else fail
        else:
            terminated = success if fail is None else success | fail
        if self.max_episode_steps is None:
            return action, info, reward, success, terminated, terminated
        done = terminated | (base.elapsed_steps >= self.max_episode_steps)
        return action, info, reward, success, terminated, done

    # ------------------------------------------------------------ EnvBase API
    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            seed = check_seed(seed, f"{type(self).__name__} seed")
        self._seed_rng = np.random.default_rng(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, *, seed=None, **kwargs):
        if self._tally.state == 2:
            raise misuse(self, "reset", closed=True)
        base, B = self._base, self.num_envs
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(B).to(self._ms_device)
        idx = (
            torch.arange(B, device=self._ms_device) if mask is None else mask.nonzero().squeeze(-1)
        )
        seeds = reset_seeds(seed, tensordict, B, self._seed_rng)
        new = self._scene_seed.clone()
        new[idx] = seeds.to(self._ms_device)[idx]
        if B == 1:
            obs, info = base.reset(seed=int(new[0]))
        else:
            obs, info = base.reset(seed=new.tolist(), options={"env_idx": idx})
        self._scene_seed, self._tally.state = new, 1
        self._success[idx] = False
        spec = self._task_spec
        if spec.distance is not None and self.task_info:
            self._d0[idx] = spec.distance(base, self._read_cond())[idx].clamp_min(1e-6)
        if self.obs_mode == "rgb":
            self._tally.render_count += 1  # base.reset rendered once
        data = self._observe(info, obs, verify=self.obs_mode == "state")
        flags = torch.zeros(3, B, 1, dtype=torch.bool, device=self._ms_device)
        data["done"], data["terminated"], data["truncated"] = flags.unbind(0)
        # (envs a partial reset leaves running keep their latch)
        data["info"] = self._info(data, self._success.unsqueeze(-1).clone())
        return self._to_td(data)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._tally.state != 1:
            raise misuse(self, "step", closed=self._tally.state == 2)
        base, H = self._base, self.action_chunk
        actions = check_action(tensordict.get("action"), self._action_shape, self._ms_device)
        # ``actions``: [B, A] for H = 1, [B, H, A] otherwise
        if self.relative_actions:
            start_q = base.agent.robot.get_qpos()[:, self._arm_joints]
            actions = actions.clone()
            actions[..., self._arm_slice] += start_q if H == 1 else start_q.unsqueeze(1)
        actions = actions.clamp(self._abs_low, self._abs_high)  # (the whole chunk at once)
        latch = self._success  # (updated in place: no Module attribute write)
        # Sub-step 0: every env of the batch is active, nothing to mask.
        first = actions if H == 1 else actions[:, 0]
        held, info, reward, success, terminated, done = self._control_step(first)
        latch.bitwise_or_(success)
        for h in range(1, H):
            active, a = None, actions[:, h]
            if bool(done.any()):
                if bool(done.all()):
                    break  # every episode of the batch ended inside the chunk
                active = ~done  # finished envs of a batch hold their last action
                a = torch.where(active.unsqueeze(-1), a, held)
            held, info, r, success, term, done_h = self._control_step(a)
            if active is not None:
                r, success = torch.where(active, r, 0.0), success & active
                term, done_h = term & active, done_h & active
            reward = reward + r
            latch.bitwise_or_(success)
            terminated, done = terminated | term, done | done_h
        truncated = done ^ terminated  # ended, not by termination: the step limit
        data = self._observe(info)
        # one fresh tensor for the four flags, one view each (stored transitions keep them)
        flags = torch.stack((done, terminated, truncated, latch)).unsqueeze(-1)
        data["done"], data["terminated"], data["truncated"], success = flags.unbind(0)
        data["reward"] = reward.unsqueeze(-1)
        data["info"] = self._info(data, success)
        return self._to_td(data)

    def step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``EnvBase.step``; a TensorDict of another batch size is refused naming ``'action'``."""
        # (TorchRL's own refusal of a batch mismatch names neither the key nor the layout)
        if tensordict.batch_size != self.batch_size:
            action = tensordict.get("action", None)
            got = tuple(action.shape) if isinstance(action, torch.Tensor) else action
            raise ValueError(
                f"{type(self).__name__}.step: the input TensorDict has batch size "
                f"{tuple(tensordict.batch_size)}, the env {tuple(self.batch_size)}; 'action' "
                f"must be {tuple(self._action_shape)} (batch first), got {got}"
            )
        return super().step(tensordict)

    def rollout(self, max_steps: int, *args, **kwargs) -> TensorDictBase:
        """``EnvBase.rollout``; ``max_steps`` must be an int >= 1."""
        check_int(max_steps, f"{type(self).__name__}.rollout max_steps", low=1)
        return super().rollout(max_steps, *args, **kwargs)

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
        env, tally = getattr(self, "_env", None), getattr(self, "_tally", None)
        if tally is not None:
            tally.state = 2
        if env is not None:
            env.close()
            self._env = None
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # older EnvBase.close signature
            super().close()
