"""ManiSkillEnv on the real simulator (CPU sim, lavapipe rendering), small sizes."""

import math
import subprocess
import sys
import textwrap

import gymnasium as gym
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_wamopd.envs import ManiSkillEnv, ManiSkillWrapper, check_task_assets

TASK = "PickCube-v1"


@pytest.fixture(scope="module")
def rgb_base():
    """One rgb ManiSkill env shared by several wrappers (building one costs seconds)."""
    import mani_skill.envs  # noqa: F401

    env = gym.make(
        TASK,
        obs_mode="rgb",
        render_backend="cpu",
        control_mode="pd_joint_pos",
        sensor_configs=dict(width=32, height=32),
    )
    yield env
    env.close()


@pytest.fixture(scope="module")
def state_env():
    env = ManiSkillEnv(TASK, obs_mode="state")
    yield env
    env.close()


@pytest.mark.parametrize("chunk", [1, 8])
def test_check_env_specs_state(chunk):
    env = ManiSkillEnv(TASK, obs_mode="state", action_chunk=chunk)
    check_env_specs(env, seed=0)
    td = env.reset(seed=0)
    assert td["observation"].shape == (1, 42)
    assert td["proprio"].shape == (1, 18) and td["proprio"].dtype == torch.float32
    assert td["task_cond"].shape == (1, 3)
    assert env.action_spec.shape == ((1, 8, 8) if chunk == 8 else (1, 8))
    env.close()


@pytest.mark.parametrize(
    "obs_mode, chunk", [("state", 1), pytest.param("rgb", 8, marks=pytest.mark.slow)]
)
def test_task_info_false_drops_task_cond_and_progress(obs_mode, chunk):
    env = ManiSkillEnv(TASK, obs_mode=obs_mode, image_size=32, action_chunk=chunk, task_info=False)
    check_env_specs(env, seed=0)
    td = env.rand_step(env.reset(seed=0))
    for out in (td, td["next"]):
        assert "task_cond" not in out.keys() and ("info", "progress") not in out.keys(True)
        assert out["info", "success"].shape == (1, 1)
    assert td["next", "reward"].shape == (1, 1) and td["next", "reward"].dtype == torch.float32
    assert "task_cond" not in env.observation_spec.keys()
    env.close()


@pytest.mark.parametrize("chunk", [1, 8])
def test_check_env_specs_rgb(rgb_base, chunk):
    env = ManiSkillWrapper(rgb_base, action_chunk=chunk, relative_actions=True)
    check_env_specs(env, seed=0)
    td = env.reset(seed=0)
    assert td["pixels"].shape == (1, 32, 32, 3) and td["pixels"].dtype == torch.uint8
    assert "observation" not in td.keys()
    assert td["info", "success"].dtype == torch.bool
    assert td["info", "progress"].shape == (1, 1)


def test_image_size_and_camera_errors():
    env = ManiSkillEnv(TASK, obs_mode="rgb", image_size=16, render_backend="cpu")
    assert env.observation_spec["pixels"].shape == (1, 16, 16, 3)
    assert env.reset(seed=0)["pixels"].shape == (1, 16, 16, 3)
    with pytest.raises(ValueError, match="unknown camera 'nope'"):
        ManiSkillWrapper(env.unwrapped, camera="nope")
    env.close()


def test_render_once_per_macro_step(rgb_base):
    env = ManiSkillWrapper(rgb_base, action_chunk=8, relative_actions=True)
    scene = env.unwrapped.scene
    calls = []
    original = scene.update_render

    def counting(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    scene.update_render = counting  # a spy on ManiSkill's render entry point
    try:
        env.render_count = 0
        env.set_seed(0)
        rollout = env.rollout(4, break_when_any_done=False)
    finally:
        scene.update_render = original
    assert rollout.shape == (1, 4)
    assert env.unwrapped.elapsed_steps.item() == 32  # 4 chunks x 8 control steps
    assert len(calls) == 5 == env.render_count  # 1 reset + 1 per macro-step, not 32


def test_chunk_equals_substeps(rgb_base):
    """A chunk of 8 == 8 single steps: summed reward, same final state."""
    single = ManiSkillWrapper(rgb_base, action_chunk=1)
    chunked = ManiSkillWrapper(rgb_base, action_chunk=8)
    gen = torch.Generator().manual_seed(0)
    td = single.reset(seed=5)
    actions = torch.rand(1, 8, 8, generator=gen) * 0.2 - 0.1  # absolute pd_joint_pos targets
    actions[..., :7] += td["proprio"][:, :7].unsqueeze(1)
    total = 0.0
    for h in range(8):
        td = single.step(td.set("action", actions[:, h]))["next"]
        total += td["reward"].item()
    td_c = chunked.reset(seed=5)
    out = chunked.step(td_c.set("action", actions))["next"]
    assert out["reward"].item() == pytest.approx(total, rel=1e-5)
    assert torch.equal(out["proprio"], td["proprio"])
    assert torch.equal(out["pixels"], td["pixels"])


def test_episode_end_inside_chunk_stops_and_latches_success():
    env = ManiSkillEnv(TASK, obs_mode="state", action_chunk=8, relative_actions=True)
    td = env.reset(seed=0)
    base = env.unwrapped
    base.goal_site.set_pose(base.cube.pose)  # put the goal at the cube: success at once
    hold = torch.zeros(1, 8, 8)
    hold[..., -1] = 1.0  # relative arm targets 0 = hold, gripper open
    out = env.step(td.set("action", hold))["next"]
    assert out["info", "success"].item() and out["terminated"].item() and out["done"].item()
    assert base.elapsed_steps.item() == 1  # the other 7 actions were not executed
    assert out["info", "progress"].item() == pytest.approx(1.0, abs=1e-4)
    env.close()


def test_truncation_inside_chunk():
    env = ManiSkillEnv(TASK, obs_mode="state", action_chunk=8, max_episode_steps=5)
    env.set_seed(0)
    rollout = env.rollout(3)
    assert rollout.shape == (1, 1)  # first macro-step already truncates
    assert rollout["next", "truncated"].all() and not rollout["next", "terminated"].any()
    assert env.unwrapped.elapsed_steps.item() == 5
    env.close()


def test_relative_actions_hold_position(rgb_base):
    env = ManiSkillWrapper(rgb_base, action_chunk=4, relative_actions=True)
    td = env.reset(seed=1)
    hold = torch.zeros(1, 4, 8)
    hold[..., -1] = 1.0
    out = env.step(td.set("action", hold))["next"]
    assert torch.allclose(out["proprio"][:, :7], td["proprio"][:, :7], atol=2e-3)


def test_seeded_resets_equal_and_different(rgb_base):
    env = ManiSkillWrapper(rgb_base)
    a, b = env.reset(seed=7), env.reset(seed=7)
    c = env.reset(TensorDict(scene_seed=torch.tensor([7]), batch_size=[1]))
    for other in (b, c):
        assert torch.equal(a["pixels"], other["pixels"])
        assert torch.equal(a["proprio"], other["proprio"])
        assert torch.equal(a["task_cond"], other["task_cond"])
    assert a["scene_seed"].tolist() == [7]
    d = env.reset(seed=8)
    assert not torch.equal(a["pixels"], d["pixels"])
    assert not torch.equal(a["task_cond"], d["task_cond"])


def test_unseeded_resets_are_replayable(state_env):
    state_env.set_seed(123)
    first = state_env.reset()
    replay = state_env.reset(seed=int(first["scene_seed"]))
    assert torch.equal(first["observation"], replay["observation"])
    state_env.set_seed(123)
    assert state_env.reset()["scene_seed"].tolist() == first["scene_seed"].tolist()


def test_task_cond_registry():
    push = ManiSkillEnv("PushCube-v1", obs_mode="state")
    td = push.reset(seed=0)
    assert torch.equal(td["task_cond"], torch.zeros(1, 3))
    assert td["info", "progress"].item() == 0.0
    push.close()
    pick = ManiSkillEnv(TASK, obs_mode="state")
    td = pick.reset(seed=0)
    base = pick.unwrapped
    assert torch.equal(td["task_cond"], base.goal_site.pose.p)
    for seed in (0, 7):  # task_cond and progress must follow re-seeds
        td = pick.reset(seed=seed)
        d0 = torch.linalg.norm(base.cube.pose.p - base.goal_site.pose.p, dim=-1)
        for _ in range(3):
            td = pick.rand_step(td)["next"]
            assert torch.equal(td["task_cond"], base.goal_site.pose.p)
            d = torch.linalg.norm(base.cube.pose.p - base.goal_site.pose.p, dim=-1)
            want = (1 - d / d0).clamp(0, 1)
            torch.testing.assert_close(td["info", "progress"].squeeze(-1), want)
    from torchrl_wamopd.envs.tasks import actor_position

    for name, actor in base.scene.actors.items():  # the fast read is the pose, exactly
        assert torch.equal(actor_position(actor), actor.pose.p), name
    pick.close()
    other = ManiSkillEnv("PullCubeTool-v1", obs_mode="state")  # not in the registry
    td = other.reset(seed=0)
    assert torch.isnan(td["info", "progress"]).all()
    assert torch.equal(td["task_cond"], torch.zeros(1, 3))
    assert torch.isnan(other.rand_step(td)["next", "info", "progress"]).all()
    other.close()


@pytest.mark.parametrize("mode", ["pd_joint_delta_pos", "pd_ee_delta_pose"])
def test_plain_control_modes(mode):
    env = ManiSkillEnv(TASK, obs_mode="state", control_mode=mode, action_chunk=2)
    assert env.action_dim == (8 if mode == "pd_joint_delta_pos" else 7)
    env.set_seed(0)
    assert env.rollout(2, break_when_any_done=False).shape == (1, 2)
    env.close()


def test_bad_actions(state_env):
    td = state_env.reset(seed=0)
    with pytest.raises(ValueError, match=r"'action' has shape \(1, 7\)"):
        state_env.step(td.set("action", torch.zeros(1, 7)))
    with pytest.raises(TypeError, match="floating-point"):
        state_env.step(td.set("action", torch.zeros(1, 8, dtype=torch.int64)))
    for bad in (float("nan"), float("inf"), -float("inf")):
        action = torch.zeros(1, 8)
        action[0, 3] = bad
        with pytest.raises(ValueError, match="NaN or inf"):
            state_env.step(td.set("action", action))
    # finite entries whose sum overflows are fine (clamped to the bounds)
    out = state_env.step(td.set("action", torch.full((1, 8), 3e38)))
    assert torch.isfinite(out["next", "observation"]).all()


@pytest.mark.parametrize("chunk", [1, 4])
def test_rand_action_matches_spec_sampling(state_env, chunk):
    """The fast ``rand_action`` draws what ``action_spec.rand()`` draws, in bounds."""
    env = state_env if chunk == 1 else ManiSkillEnv(TASK, obs_mode="state", action_chunk=chunk)
    td = env.reset(seed=0)
    torch.manual_seed(3)
    expected = env.action_spec.rand()
    torch.manual_seed(3)
    action = env.rand_action(td)["action"]
    assert torch.equal(action, expected) and env.action_spec.is_in(action)
    assert env.rand_action()["action"].shape == env.action_spec.shape
    if chunk != 1:
        env.close()


def test_step_outputs_are_fresh_tensors(state_env):
    """Entries of one step's output are not reused by the next (stored data stays put)."""
    td = state_env.reset(seed=0)
    first = state_env.rand_step(td)["next"]
    snapshot = first.clone()
    second = state_env.rand_step(first.exclude("reward"))["next"]
    for key in first.keys(True, True):
        assert first[key].data_ptr() != second[key].data_ptr(), key
        assert torch.equal(first[key], snapshot[key]), key


@pytest.mark.parametrize("task", [TASK, "PushCube-v1"])
def test_state_proprio_is_the_robot_state_and_its_own_tensor(task):
    """State-mode proprio is copied from the flat state; it must stay qpos + qvel."""
    env = ManiSkillEnv(task, obs_mode="state", control_mode="pd_joint_delta_pos")
    robot = env.unwrapped.agent.robot
    td = env.reset(seed=3)
    for _ in range(4):
        expected = torch.cat([robot.get_qpos(), robot.get_qvel()], dim=-1)
        assert torch.equal(td["proprio"], expected)
        assert (
            td["proprio"].untyped_storage().data_ptr()
            != td["observation"].untyped_storage().data_ptr()
        )
        td = env.rand_step(td)["next"]
    assert env._proprio_in_state == 18  # the fast path is the one in use
    env.close()


def test_bad_construction():
    with pytest.raises(KeyError, match="unknown ManiSkill task 'PickCub-v1'"):
        ManiSkillEnv("PickCub-v1")
    with pytest.raises(ValueError, match="unsupported obs_mode 'depth'"):
        ManiSkillEnv(TASK, obs_mode="depth")
    with pytest.raises(ValueError, match="unsupported control_mode 'bogus'"):
        ManiSkillEnv(TASK, control_mode="bogus")
    with pytest.raises(ValueError, match="relative_actions=True needs control_mode"):
        ManiSkillEnv(TASK, control_mode="pd_joint_delta_pos", relative_actions=True)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="needs CUDA"):
            ManiSkillEnv(TASK, num_envs=4)


@pytest.mark.slow
def test_missing_assets_raise_without_prompt():
    """A YCB task must raise naming the asset group, never wait on stdin."""
    from mani_skill.utils import assets

    if assets.is_data_source_downloaded("ycb"):
        pytest.skip("YCB assets are downloaded on this machine")
    code = textwrap.dedent(
        """
        from torchrl_wamopd.envs import ManiSkillEnv
        try:
            ManiSkillEnv("PickSingleYCB-v1")
        except ValueError as err:
            print("ERR", err)
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "ERR task 'PickSingleYCB-v1' needs asset group 'ycb'" in proc.stdout, proc.stderr
    with pytest.raises(ValueError, match="asset group 'ycb'"):
        check_task_assets("PickSingleYCB-v1")


@pytest.mark.parametrize(
    "obs_mode, chunk, limit, task_info",
    [("state", 1, 3, True), ("state", 4, 7, True), ("rgb", 4, 7, True), ("state", 1, 3, False)],
)
def test_step_equals_a_maniskill_step_loop(obs_mode, chunk, limit, task_info):
    """One macro-step == ``chunk`` calls of ManiSkill's own ``env.step``, bit for bit.

    A raw gym env and the wrapper run the same seeds and actions, over a truncation
    (inside a chunk for chunk 4), a success put in place mid-episode (latched until
    the episode ends) and the resets after them: observation, proprio, the reward
    summed in float32, the flags, the latch, the scene seed and the progress all
    agree with what the raw loop gives.
    """
    import mani_skill.envs  # noqa: F401  (registers the tasks with gymnasium)

    control = "pd_joint_delta_pos"
    kwargs = dict(obs_mode=obs_mode, control_mode=control, max_episode_steps=limit)
    if obs_mode == "rgb":
        kwargs.update(render_backend="cpu", sensor_configs=dict(width=32, height=32))
    else:
        kwargs.update(render_backend="none")
    raw = gym.make(TASK, **kwargs)
    rbase = raw.unwrapped
    env = ManiSkillEnv(
        TASK,
        obs_mode=obs_mode,
        image_size=32,
        action_chunk=chunk,
        control_mode=control,
        max_episode_steps=limit,
        task_info=task_info,
    )
    base = env.unwrapped
    assert env._fast_flatten is False

    def raw_reset(seed):
        obs, _ = raw.reset(seed=seed)
        d0 = torch.linalg.norm(rbase.cube.pose.p - rbase.goal_site.pose.p, dim=-1)
        return obs, d0.clamp_min(1e-6)

    def raw_obs(obs):
        return obs["sensor_data"][env.camera]["rgb"] if obs_mode == "rgb" else obs

    td = env.reset(seed=11)
    obs, d0 = raw_reset(11)
    assert env._fast_flatten is (obs_mode == "state")  # checked at the first reset
    assert torch.equal(td[env._obs_key], raw_obs(obs))
    gen = torch.Generator().manual_seed(0)
    flags_seen = set()
    for i in range(8):
        action = (torch.rand(env.action_spec.shape, generator=gen) - 0.5) * 0.4
        if i == 3:  # goal at the cube, the arm held: success from here on
            for b in (base, rbase):
                b.goal_site.set_pose(b.cube.pose)
            action.zero_()
        out = env.step(td.set("action", action))["next"]
        reward, latched, terminated, truncated = torch.zeros(1), False, False, False
        for h in range(chunk):
            obs, r, term, trunc, info = raw.step(action if chunk == 1 else action[:, h])
            reward = reward + r
            latched = latched or bool(info["success"])
            terminated, truncated = bool(term), bool(trunc) and not bool(term)
            if terminated or truncated:
                break
        robot = rbase.agent.robot
        expected = {
            env._obs_key: raw_obs(obs),
            "proprio": torch.cat([robot.get_qpos(), robot.get_qvel()], dim=-1),
            "reward": reward.unsqueeze(-1),
            "terminated": torch.tensor([[terminated]]),
            "truncated": torch.tensor([[truncated]]),
            "done": torch.tensor([[terminated or truncated]]),
            ("info", "success"): torch.tensor([[latched]]),
            "scene_seed": td["scene_seed"],
        }
        for key, want in expected.items():
            got = out[key]
            assert got.dtype == want.dtype and got.shape == want.shape, key
            assert torch.equal(got, want), (i, key)
        if task_info:
            d = torch.linalg.norm(rbase.cube.pose.p - rbase.goal_site.pose.p, dim=-1)
            want = (1 - d / d0).clamp(0, 1).unsqueeze(-1)
            torch.testing.assert_close(out["info", "progress"], want)
            assert torch.equal(out["task_cond"], rbase.goal_site.pose.p)
        else:
            assert "task_cond" not in out.keys() and "progress" not in out["info"].keys()
        flags_seen.update(k for k in ("terminated", "truncated") if out[k].item())
        td = out
        if td["done"].item():
            td = env.reset(seed=12 + i)
            obs, d0 = raw_reset(12 + i)
            assert torch.equal(td[env._obs_key], raw_obs(obs))
            assert not td["info", "success"].item()
    assert flags_seen == {"terminated", "truncated"}  # the runs hit the limit and a success
    env.close()
    raw.close()


def test_camera_fov_narrows_the_view():
    """``camera_fov`` sets the sensors' field of view: same pose, the cube covers more pixels."""
    red = {}
    for fov in (None, 1.0):
        env = ManiSkillEnv(TASK, obs_mode="rgb", image_size=32, camera_fov=fov)
        cfg = env.unwrapped.scene.sensors[env.camera].config
        assert cfg.fov == pytest.approx(math.pi / 2 if fov is None else fov)
        assert env.camera_fov == fov
        pixels = env.reset(seed=0)["pixels"][0].int()
        # the red cube: red channel high, green and blue low
        red[fov] = int(
            ((pixels[..., 0] > 120) & (pixels[..., 1] < 60) & (pixels[..., 2] < 60)).sum()
        )
        env.close()
    assert red[1.0] >= 2 * red[None] > 0
    for bad in (0.0, -1.0, math.pi, 4.0):
        with pytest.raises(ValueError, match="camera_fov must be in"):
            ManiSkillEnv(TASK, obs_mode="rgb", camera_fov=bad)
    with pytest.raises(ValueError, match="camera_fov is for obs_mode='rgb'"):
        ManiSkillEnv(TASK, obs_mode="state", camera_fov=1.0)
    with pytest.raises(ValueError, match="not both"):
        ManiSkillEnv(TASK, obs_mode="rgb", camera_fov=1.0, sensor_configs=dict(width=32))


def test_task_functions_of_every_registered_task():
    """Every registered task's task_cond / distance: torch tensors of the spec's shape.

    Pose reads are the actors' poses exactly; the progress stays in [0, 1].
    """
    from torchrl_wamopd.envs.tasks import TASKS, actor_position

    for task, spec in TASKS.items():
        env = ManiSkillEnv(task, obs_mode="state")
        base = env.unwrapped
        for seed in (0, 3):
            td = env.rand_step(env.reset(seed=seed))["next"]  # (moved once)
            for actor in base.scene.actors.values():
                assert torch.equal(actor_position(actor), actor.pose.p), (task, actor.name)
            G = spec.task_cond_dim
            cond = spec.task_cond(base) if spec.task_cond is not None else torch.zeros(1, G)
            assert cond.shape == (1, G) and torch.equal(td["task_cond"], cond.float()), task
            d = spec.distance(base, cond)
            assert isinstance(d, torch.Tensor) and d.shape == (1,), task
            assert d.dtype == torch.float32 and bool(torch.isfinite(d).all()), task
            assert 0.0 <= td["info", "progress"].item() <= 1.0, task
        env.close()


def test_draw_triangle_task_cond_is_its_corners_in_drawing_order():
    # G = 6: the goal triangle's corners (x, y), vertex 0 first, as the planner draws.
    env = ManiSkillEnv("DrawTriangle-v1", obs_mode="state")
    assert env.observation_spec["task_cond"].shape == (1, 6)
    conds = []
    for seed in (0, 1):
        td = env.reset(seed=seed)
        corners = env.unwrapped.vertices[0, :, :2].float().reshape(1, 6)
        assert torch.equal(td["task_cond"], corners)
        conds.append(td["task_cond"])
        td = env.rand_step(td)
        assert torch.equal(td["next", "task_cond"], corners)  # fixed within an episode
    assert not torch.equal(*conds)  # a new triangle per scene
    # and one side of the equilateral goal is about as long as the others
    c = conds[0].reshape(3, 2)
    sides = (c - c.roll(1, 0)).norm(dim=-1)
    assert float(sides.max() - sides.min()) < 1e-4
    env.close()


def test_drawing_task_step_limit_is_a_clear_error():
    # ManiSkill's DrawTriangle keeps one paint dot per step in a 300-slot buffer:
    # a longer episode would fail with an IndexError deep inside the task.
    with pytest.raises(ValueError, match=r"DrawTriangle-v1 runs at most 300 control steps"):
        ManiSkillEnv("DrawTriangle-v1", obs_mode="state", max_episode_steps=301)
    env = ManiSkillEnv("DrawTriangle-v1", obs_mode="state")  # the task's own limit
    assert env.max_episode_steps == 300 and env.action_spec.shape[-1] == 7
    env.close()


@pytest.mark.parametrize("task,obj", [("PokeCube-v1", "cube"), ("RollBall-v1", "ball")])
def test_planner_less_tasks_measure_progress(task, obj):
    env = ManiSkillEnv(task, obs_mode="state")
    td = env.reset(seed=3)
    base = env._base
    d0 = torch.linalg.norm((getattr(base, obj).pose.p - base.goal_region.pose.p)[..., :2], dim=-1)
    for _ in range(3):
        td = env.rand_step(td)["next"]
    d = torch.linalg.norm((getattr(base, obj).pose.p - base.goal_region.pose.p)[..., :2], dim=-1)
    torch.testing.assert_close(td["info", "progress"].squeeze(-1), (1 - d / d0).clamp(0, 1))
    assert torch.equal(td["task_cond"], torch.zeros(1, 3))
    env.close()
