"""The ManiSkill env (real simulator, PushCube-v1): construction arguments and misuse."""

from __future__ import annotations

import torch
from _harness import case, fresh_state_env, state_env
from tensordict import TensorDict


def env_kw(**kw):
    return fresh_state_env(**kw)


# -- construction ----------------------------------------------------------------------------
@case("env", "obs_mode")
def env_obs_mode_pointcloud():
    env_kw(obs_mode="pointcloud")


@case("env", "task", "pushcube")
def env_task_lowercase():
    from torchrl_wamopd.envs import ManiSkillEnv

    ManiSkillEnv("pushcube-v1")


@case("env", "task")
def env_task_not_a_string():
    from torchrl_wamopd.envs import ManiSkillEnv

    ManiSkillEnv(("PushCube-v1",))


@case("env", "image_size")
def env_image_size_float():
    env_kw(obs_mode="rgb", image_size=16.5)


@case("env", "action_chunk")
def env_zero_action_chunk():
    env_kw(action_chunk=0)


@case("env", "control_mode")
def env_bad_control_mode():
    env_kw(control_mode="pd_warp")


@case("env", "num_envs")
def env_zero_num_envs():
    env_kw(num_envs=0)


@case("env", "max_episode_steps")
def env_negative_max_episode_steps():
    env_kw(max_episode_steps=-5)


@case("env", "sim_backend")
def env_bad_sim_backend():
    env_kw(sim_backend="tpu")


@case("env", "camera")
def env_unknown_camera():
    env_kw(obs_mode="rgb", image_size=16, camera="ceiling_cam")


@case("env", "camera_fov")
def env_camera_fov_zero():
    env_kw(obs_mode="rgb", image_size=16, camera_fov=0.0)


@case("env", "seed")
def env_seed_string():
    env_kw(seed="zero")


@case("env", "relative_actions")
def env_relative_actions_without_joint_pos():
    """relative_actions=True means deltas to pd_joint_pos targets; with ee control it is moot."""
    env_kw(relative_actions=True, control_mode="pd_ee_delta_pose")


@case("env", "task_info")
def env_task_info_string():
    env_kw(task_info="yes")


# -- use ---------------------------------------------------------------------------------------
@case("env", "seed")
def env_reset_seed_float():
    state_env().reset(seed=1.5)


@case("env", "seed")
def env_reset_seed_too_large():
    state_env().reset(seed=2**40)


@case("env", "scene_seed")
def env_reset_td_scene_seed_negative():
    env = state_env()
    env.reset(TensorDict({"scene_seed": torch.tensor([-4])}, [1]))


@case("env", "action")
def env_step_action_wrong_dim():
    env = state_env()
    td = env.reset(seed=1)
    td["action"] = torch.zeros(1, 2, 5)
    env.step(td)


@case("env", "action")
def env_step_action_int_dtype():
    env = state_env()
    td = env.reset(seed=1)
    td["action"] = torch.zeros(1, 2, 8, dtype=torch.int64)
    env.step(td)


@case("env", "action")
def env_step_action_nan():
    env = state_env()
    td = env.reset(seed=1)
    td["action"] = torch.full((1, 2, 8), float("nan"))
    env.step(td)


@case("env", "action")
def env_step_without_action():
    env = state_env()
    td = env.reset(seed=1)
    env.step(td)


@case("env", "action")
def env_step_action_missing_batch():
    """An action for one env without its batch dim [H, A] instead of [1, H, A]."""
    env = state_env()
    td = env.reset(seed=1)
    td.set("action", torch.zeros(1, 2, 8))
    td = td[0]
    env.step(td)


@case("env", "rollout", "max_steps")
def env_rollout_zero_steps():
    state_env().rollout(0)


@case("env", "make_env_fn", "task")
def env_fn_unknown_task_on_call():
    """make_env_fn refuses an unknown task when it is made, not in a worker later."""
    from torchrl_wamopd.envs import make_env_fn

    make_env_fn("NoSuchTask-v9")


@case("env", "frames_per_batch")
def collector_zero_frames():
    from torchrl_wamopd.envs import make_collector, make_env_fn

    make_collector(make_env_fn("PushCube-v1"), None, frames_per_batch=0, total_frames=10)


@case("env", "set_seed", "seed")
def env_set_seed_negative():
    state_env().set_seed(-1)


@case("env", "closed", "close")
def env_rollout_after_close():
    env = env_kw(action_chunk=2)
    env.reset(seed=0)
    env.close()
    env.rollout(1)
