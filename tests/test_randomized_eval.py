"""Randomised evaluation on the real simulator: per-scene draws, pairing, cache keys, CLI.

Every factor must change what the camera sees or the initial state, the same scene seed
must give the same randomised scene in two builds and on a revisit, every policy of a
unit must start from the same randomised observation, and a randomised unit must never
take an unrandomised cached outcome.
"""

from __future__ import annotations

import json

import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.envs.randomize import (
    DEFAULTS,
    FACTORS,
    RandomizeSpec,
    UnsupportedRandomization,
    randomize_env,
    supported_factors,
    unit_draws,
)
from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
from torchrl_wamopd.evaluation.cache import OutcomeCache
from torchrl_wamopd.workflow_config import EvalConfig

TASK, SIZE, SEED = "PushCube-v1", 32, 1000003


def _rgb(spec=None, task=TASK):
    return ManiSkillEnv(task, obs_mode="rgb", image_size=SIZE, randomize=spec)


def _first(env, seed=SEED) -> dict:
    td = env.reset(seed=seed)
    base = env.unwrapped
    return {
        "pixels": td["pixels"].clone(),
        "qpos": base.agent.robot.get_qpos().clone(),
        "cube_z": float(base.obj.pose.p[0, 2]) if hasattr(base, "obj") else None,
        "half_size": _collision_half_size(base) if hasattr(base, "obj") else None,
    }


def _collision_half_size(base) -> float:
    import sapien

    (body,) = [c for c in base.obj._objs[0].components
               if isinstance(c, sapien.physx.PhysxRigidDynamicComponent)]  # fmt: skip
    return float(body.collision_shapes[0].half_size[2])


@pytest.fixture(scope="module")
def plain():
    """The unrandomised first observation of the test scene."""
    env = _rgb()
    try:
        yield _first(env)
    finally:
        env.close()


# ------------------------------------------------------------------ spec, draws (no sim)
@pytest.mark.parametrize(
    "kwargs, error, words",
    [
        ({"camera_pos": -0.1}, ValueError, "RandomizeSpec.camera_pos must be >= 0.0"),
        ({"object_scale": 1.0}, ValueError, "RandomizeSpec.object_scale must be <= 0.9"),
        ({"light_color": "x"}, TypeError, "RandomizeSpec.light_color must be a number"),
        ({"seed": -1, "camera_pos": 0.1}, ValueError, "RandomizeSpec.seed must be in"),
        ({}, ValueError, "RandomizeSpec varies nothing"),
    ],
)
def test_bad_specs_are_refused_naming_the_field(kwargs, error, words):
    with pytest.raises(error, match=words):
        RandomizeSpec(**kwargs)


def test_bad_strings_and_configs_name_the_field():
    with pytest.raises(ValueError, match="'camera=0.1' is not NAME=VALUE"):
        RandomizeSpec.from_string("camera=0.1")
    with pytest.raises(ValueError, match="camera_pos='x' is not a number"):
        RandomizeSpec.from_string("camera_pos=x")
    with pytest.raises(ValueError, match="EvalConfig.randomize: RandomizeSpec.object_scale"):
        EvalConfig(randomize="object_scale=2")
    with pytest.raises(UnsupportedRandomization, match="EvalConfig.randomize: .*'object_color'"):
        EvalConfig(task="DrawSVG-v1", randomize="object_color=0.1")
    with pytest.raises(KeyError, match="no field"):
        RandomizeSpec.from_dict({"camera_pos": 0.1, "fog": 1})
    assert EvalConfig(randomize="default").to_dict()["randomize"] == "default"
    assert "randomize" not in EvalConfig().to_dict()  # unrandomised records as before


def test_unsupported_factors_name_the_task_and_the_factor():
    with pytest.raises(UnsupportedRandomization, match=r"'object_scale' .* 'DrawSVG-v1'"):
        RandomizeSpec(object_scale=0.1).check_task("DrawSVG-v1")
    state = r"'camera_pos' .*'PushCube-v1' \(obs_mode='state'\)"
    with pytest.raises(UnsupportedRandomization, match=state):
        ManiSkillEnv(TASK, obs_mode="state", randomize=RandomizeSpec(camera_pos=0.02))
    assert set(supported_factors(TASK)) == set(FACTORS)
    default = RandomizeSpec.from_string("default,object_scale=0,seed=4", task="DrawSVG-v1")
    assert default.factors == supported_factors("DrawSVG-v1") and default.seed == 4


def test_draws_depend_on_the_scene_seed_and_the_randomisation_seed_alone():
    spec = RandomizeSpec(**DEFAULTS, seed=2)
    torch.manual_seed(0)
    a = unit_draws(spec, SEED)
    torch.manual_seed(1)
    import numpy as np

    np.random.seed(5)
    assert unit_draws(spec, SEED) == a  # no global RNG
    assert unit_draws(spec, SEED + 1) != a
    assert unit_draws(RandomizeSpec(**DEFAULTS, seed=3), SEED) != a
    # each factor has its own stream: switching another factor off leaves it unchanged
    only = unit_draws(RandomizeSpec(camera_pos=DEFAULTS["camera_pos"], seed=2), SEED)
    assert only.cameras["base_camera"][0] == a.cameras["base_camera"][0]
    assert only.object_scale == 1.0 and a.object_scale != 1.0


# ------------------------------------------------------------------ the real simulator
@pytest.mark.parametrize("factor", list(FACTORS))
def test_every_factor_changes_the_scene(factor, plain):
    """Each factor alone: the first frame (or the initial qpos / the cube) differs."""
    env = _rgb(RandomizeSpec(**{factor: DEFAULTS[factor]}, seed=0))
    try:
        got = _first(env)
    finally:
        env.close()
    if factor != "object_scale":  # (at 32 px a cube 7 % larger may cover the same pixels)
        assert not torch.equal(got["pixels"], plain["pixels"]), factor
    if factor == "robot_qpos_noise":
        assert (got["qpos"][0, :7] - plain["qpos"][0, :7]).abs().max() > 1e-3
        assert torch.equal(got["qpos"][0, 7:], plain["qpos"][0, 7:])  # gripper left alone
    else:
        assert torch.equal(got["qpos"], plain["qpos"]), factor
    if factor == "object_scale":  # the physics: the cube rests at its new half size
        assert abs(got["cube_z"] - plain["cube_z"]) > 1e-4
        assert got["half_size"] == pytest.approx(got["cube_z"], abs=1e-5)
    else:
        assert got["cube_z"] == pytest.approx(plain["cube_z"], abs=1e-6), factor


def test_one_scene_seed_gives_one_scene_in_two_builds_and_on_a_revisit(plain):
    spec = RandomizeSpec(**DEFAULTS, seed=1)
    a, b = _rgb(spec), _rgb(spec)
    try:
        first = _first(a)
        other = _first(a, SEED + 1)  # another scene seed: another scene
        again = _first(a)  # back to the first: rebuilt with its draws
        fresh = _first(b)
    finally:
        a.close()
        b.close()
    assert not torch.equal(first["pixels"], plain["pixels"])
    assert not torch.equal(other["pixels"], first["pixels"])
    for got in (again, fresh):
        assert torch.equal(got["pixels"], first["pixels"])
        assert torch.equal(got["qpos"], first["qpos"]) and got["cube_z"] == first["cube_z"]


@pytest.mark.slow
def test_drawsvg_default_factors_change_the_scene_and_repeat_per_scene_seed():
    """DrawSVG-v1 (panda_stick, no object): camera, lighting and arm start, all at once."""
    kw = dict(obs_mode="rgb", image_size=SIZE, control_mode="pd_joint_pos", relative_actions=True)
    spec = RandomizeSpec.from_string("default", task="DrawSVG-v1")
    assert spec.factors == supported_factors("DrawSVG-v1")
    plain, rnd = ManiSkillEnv("DrawSVG-v1", **kw), ManiSkillEnv("DrawSVG-v1", randomize=spec, **kw)
    try:
        ref, got = _first(plain), _first(rnd)
        _first(rnd, SEED + 1)
        again = _first(rnd)
    finally:
        plain.close()
        rnd.close()
    assert not torch.equal(got["pixels"], ref["pixels"])
    assert (got["qpos"] - ref["qpos"]).abs().max() > 1e-3
    assert torch.equal(again["pixels"], got["pixels"]) and torch.equal(again["qpos"], got["qpos"])


def test_randomize_env_twice_and_refusals():
    spec = RandomizeSpec(robot_qpos_noise=0.1)
    env = ManiSkillEnv(TASK, obs_mode="state", randomize=spec)
    try:
        assert randomize_env(env, spec) is spec  # an equal spec: nothing to do
        with pytest.raises(ValueError, match="already randomised"):
            randomize_env(env, RandomizeSpec(robot_qpos_noise=0.2))
        with pytest.raises(ValueError, match="one named scene seed"):
            env.unwrapped.reset()
    finally:
        env.close()
    with pytest.raises(TypeError, match="needs a ManiSkill env"):
        randomize_env(object(), spec)


def _linear(seed: int, key: str = "proprio", width: int = 18):
    g = torch.Generator().manual_seed(seed)
    lin = torch.nn.Linear(width, 8)
    with torch.no_grad():
        lin.weight.copy_(0.3 * torch.randn(8, width, generator=g))
        lin.bias.zero_()
    return TensorDictModule(torch.nn.Sequential(lin, torch.nn.Tanh()), [key], ["action"])


def test_two_policies_see_the_same_randomised_scene_of_each_unit(plain):
    spec = RandomizeSpec(**DEFAULTS, seed=5)
    pair = {"a": _linear(0), "b": _linear(1)}
    kw = dict(task=TASK, noise_banks=[0], max_macro_steps=1, progress_bar=False)
    rnd = paired_evaluate(pair, PairedSpec(_rgb, seeds=[SEED, SEED + 1], randomize=spec, **kw))
    ref = paired_evaluate({"a": pair["a"]}, PairedSpec(_rgb, seeds=[SEED], **kw))
    assert rnd.config["randomize"] == spec.to_dict() and "randomize" not in ref.config
    hashes = [{n: o["first_obs_sha256"] for n, o in u["outcomes"].items()} for u in rnd.units]
    assert all(h["a"] == h["b"] for h in hashes)  # paired: one scene per unit
    assert hashes[0]["a"] != hashes[1]["a"]  # two scene seeds, two scenes
    assert hashes[0]["a"] != ref.units[0]["outcomes"]["a"]["first_obs_sha256"]
    assert "Randomised scenes (" in rnd.to_markdown() and "seed=5" in rnd.to_markdown()
    assert "Randomised scenes" not in ref.to_markdown()


def test_a_randomised_unit_never_takes_an_unrandomised_cached_outcome(tmp_path):
    calls = []

    def state_env():
        calls.append(1)
        return ManiSkillEnv(TASK, obs_mode="state")

    cache = OutcomeCache(tmp_path / "cache", env_key="state")
    spec = RandomizeSpec(robot_qpos_noise=0.1, object_scale=0.2, seed=0)
    policies = {"ref": _linear(0, "observation", 35)}
    kw = dict(task=TASK, seeds=[SEED], noise_banks=[0], max_macro_steps=1, progress_bar=False,
              cache=cache)  # fmt: skip
    plain = paired_evaluate(policies, PairedSpec(state_env, **kw), cached=["ref"])
    again = paired_evaluate(policies, PairedSpec(state_env, **kw), cached=["ref"])
    assert again.config["cached"] == ["ref"] and len(calls) == 1  # the plain run is cached
    rnd = paired_evaluate(policies, PairedSpec(state_env, randomize=spec, **kw), cached=["ref"])
    assert rnd.config["cached"] == [] and len(calls) == 2  # it ran: no plain outcome reused
    assert rnd.config["randomize"] == spec.to_dict()
    first = [r.units[0]["outcomes"]["ref"]["first_obs_sha256"] for r in (plain, rnd)]
    assert first[0] != first[1]
    rnd2 = paired_evaluate(policies, PairedSpec(state_env, randomize=spec, **kw), cached=["ref"])
    assert rnd2.config["cached"] == ["ref"] and len(calls) == 2  # its own outcomes are kept
    assert rnd2.config["randomize"] == spec.to_dict()
    assert rnd2.units == rnd.units


def _state_env():
    return ManiSkillEnv(TASK, obs_mode="state")


def _by_unit(result) -> dict:
    return {
        (u["seed"], u["bank"]): {
            n: {k: v for k, v in o.items() if k != "wall_s"} for n, o in u["outcomes"].items()
        }
        for u in result.units
    }


@pytest.mark.slow
def test_a_units_scene_depends_neither_on_the_order_nor_on_the_process():
    """Seeds in reverse order and two worker processes give each unit's serial outcomes."""
    spec = RandomizeSpec(robot_qpos_noise=0.1, object_scale=0.2, seed=9)
    policies = {"a": _linear(0, "observation", 35), "b": _linear(1, "observation", 35)}
    kw = dict(task=TASK, noise_banks=[0], max_macro_steps=2, progress_bar=False, randomize=spec)
    seeds = [SEED, SEED + 1, SEED + 2]
    serial = paired_evaluate(policies, PairedSpec(_state_env, seeds=seeds, **kw))
    backwards = paired_evaluate(policies, PairedSpec(_state_env, seeds=seeds[::-1], **kw))
    workers = paired_evaluate(
        policies, PairedSpec(_state_env, seeds=seeds, backend="process", num_workers=2, **kw)
    )
    assert _by_unit(backwards) == _by_unit(serial) == _by_unit(workers)
    assert workers.config["randomize"] == spec.to_dict()


@pytest.mark.slow
def test_eval_cli_randomize_states_the_spec_in_the_record_and_the_report(tmp_path):
    """`wamopd eval --randomize default,seed=1` on one unit of the packaged PushCube pair."""
    from torchrl_wamopd.cli import main

    argv = ["eval", "--task", TASK, "--seeds", "1", "--banks", "0", "--max-macro-steps", "1",
            "--randomize", "default,seed=1", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    record = json.loads((tmp_path / "paired.json").read_text())
    expected = RandomizeSpec.from_string("default,seed=1", task=TASK).to_dict()
    assert record["config"]["randomize"] == expected
    (unit,) = record["units"]
    firsts = {o["first_obs_sha256"] for o in unit["outcomes"].values()}
    assert len(firsts) == 1  # teacher and released start from one randomised scene
    assert "Randomised scenes (" in (tmp_path / "paired.md").read_text()
    assert json.loads((tmp_path / "command.json").read_text())["randomize"] == "default,seed=1"
