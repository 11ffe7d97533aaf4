"""The package imports and ManiSkill renders on the CPU (proves the Vulkan install)."""

import json

import numpy as np
import pytest

import torchrl_wamopd
from torchrl_wamopd.cli import main


def test_version():
    assert torchrl_wamopd.__version__.count(".") == 2


def test_subpackages_import():
    import importlib

    for name in [
        "envs",
        "models",
        "modules",
        "objectives",
        "transforms",
        "trainers",
        "evaluation",
        "baselines",
    ]:
        mod = importlib.import_module(f"torchrl_wamopd.{name}")
        for exported in mod.__all__:
            assert hasattr(mod, exported), f"{name} exports missing {exported}"


def test_pickcube_cpu_render_not_blank():
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401

    env = gym.make(
        "PickCube-v1",
        obs_mode="rgb",
        render_backend="cpu",
        sensor_configs=dict(width=64, height=64),
    )
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample() * 0)
    rgb = obs["sensor_data"]["base_camera"]["rgb"][0].cpu().numpy()
    env.close()
    assert rgb.shape == (64, 64, 3) and rgb.dtype == np.uint8
    assert rgb.std() > 10, "rendered frame is blank"
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 50


@pytest.mark.slow
def test_cli_smoke_writes_frame(tmp_out):
    assert main(["smoke", "--steps", "3", "--out", str(tmp_out)]) == 0
    summary = json.loads((tmp_out / "summary.json").read_text())
    assert summary["frame_shape"] == [64, 64, 3]
    assert summary["frame_std"] > 10
    assert (tmp_out / "frame.png").stat().st_size > 1000
