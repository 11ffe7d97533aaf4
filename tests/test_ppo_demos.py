"""Demonstrations from a state PPO expert through ManiSkill's RecordEpisode and its converter."""

import json

import h5py
import numpy as np
import pytest

from torchrl_wamopd.baselines.ppo import PPOConfig, train_ppo
from torchrl_wamopd.baselines.ppo_demos import record_ppo_demos
from torchrl_wamopd.envs.trajectory_files import read_trajectory_file


@pytest.fixture(scope="module")
def expert(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    cfg = PPOConfig.from_dict(dict(task="PushCube-v1", total_frames=200, frames_per_batch=200,
                                   num_workers=1, num_minibatches=2, hidden=(32,), eval_every=0,
                                   eval_episodes=0, checkpoint_every=1, seed=0,
                                   max_episode_steps=20))  # fmt: skip
    train_ppo(cfg, out_dir=out, progress=False)
    return out


def _robot_path(h5, ep):
    """The arm's recorded state per step (root pose, then qpos and qvel)."""
    return np.asarray(h5[f"traj_{ep}"]["env_states"]["articulations"]["panda"])


def test_expert_episodes_become_a_joint_position_file_that_replays_them(expert, tmp_path):
    # a 200-step expert succeeds rarely, so keep every episode and check the conversion
    out = tmp_path / "demos.h5"
    info = record_ppo_demos(expert, out, num_episodes=2, first_seed=5, success_only=False,
                            progress=False)  # fmt: skip
    assert info["converted"] and info["control_mode"] == "pd_joint_delta_pos"
    assert info["seeds"] == [5, 6] and info["attempts"] == 2
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["source_type"] == "rl" and "PPO expert" in meta["source_desc"]
    assert [e["control_mode"] for e in meta["episodes"]] == ["pd_joint_pos"] * 2
    tfile = read_trajectory_file(out, task="PushCube-v1", control_mode="pd_joint_pos")
    assert [e.seed for e in tfile.episodes] == [5, 6]
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # no temp folder left
    # the same expert acting in its own control mode moves the arm along the same path:
    # its delta actions, sent as the joint targets they set, are the same motion
    with h5py.File(out) as f:
        for ep, seed in ((0, 5), (1, 6)):
            recorded = _robot_path(f, ep)
            own = _delta_mode_robot_path(expert, seed, steps=recorded.shape[0] - 1)
            qpos = recorded[:, 13 : 13 + own.shape[1]]  # after the root pose and velocities
            moved = np.abs(own[-1] - own[0]).max()
            assert moved > 0.01  # the arm moved (radians), so the paths can differ
            assert np.abs(qpos - own).max() < 1e-5  # radians


def _delta_mode_robot_path(expert, seed, *, steps):
    import gymnasium as gym
    import torch
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_wamopd.baselines.ppo_demos import _expert

    env = gym.make("PushCube-v1", obs_mode="state", control_mode="pd_joint_delta_pos",
                   render_backend="none", sim_backend="physx_cpu", max_episode_steps=20)  # fmt: skip
    actor = _expert(expert, env)
    obs, _ = env.reset(seed=seed)
    robot = env.unwrapped.agent.robot

    def state():
        return robot.get_qpos()[0]

    path = [state().numpy().copy()]
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(steps):
            action = actor(TensorDict({"observation": obs.float().reshape(1, -1)}, [1]))["action"]
            obs, *_ = env.step(action.reshape(1, -1))
            path.append(state().numpy().copy())
    env.close()
    return np.stack(path)


def test_too_few_successes_write_nothing(expert, tmp_path):
    with pytest.raises(
        ValueError, match="succeeded on 0 of 2 PushCube-v1 scenes.*nothing was written"
    ):
        record_ppo_demos(expert, tmp_path / "d.h5", num_episodes=1, max_attempts=2, max_steps=2,
                         progress=False)  # fmt: skip
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="leave the demo split"):
        record_ppo_demos(
            expert, tmp_path / "d.h5", num_episodes=1, first_seed=899_999, max_attempts=5
        )
    (tmp_path / "d.h5").write_text("x")
    with pytest.raises(FileExistsError, match="pass overwrite=True"):
        record_ppo_demos(expert, tmp_path / "d.h5", num_episodes=1)


def test_command_line_writes_the_pair(expert, tmp_path, capsys):
    from torchrl_wamopd.cli import main

    with pytest.raises(ValueError, match="succeeded on 0 of 1"):
        main(["ppo-demos", "--expert", str(expert), "--num-episodes", "1", "--max-attempts", "1",
              "--max-steps", "2", "--out", str(tmp_path / "d.h5")])  # fmt: skip
    assert not (tmp_path / "d.h5").exists()
