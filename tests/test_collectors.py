"""Collector factory over ManiSkillEnv: one process and forkserver workers."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_wamopd.envs.collectors import make_collector, make_env_fn

ENV_FN = make_env_fn("PushCube-v1", obs_mode="state", action_chunk=4, max_episode_steps=8)


def _scene_seeds(**kwargs):
    collector = make_collector(ENV_FN, frames_per_batch=4, total_frames=8, **kwargs)
    batches = list(collector)
    collector.shutdown()
    return batches, torch.cat([b["scene_seed"].reshape(-1) for b in batches])


def test_single_process_collector_is_seeded():
    batches, seeds = _scene_seeds(seed=3)
    assert [b.shape for b in batches] == [torch.Size([1, 4])] * 2
    batch = batches[0]
    assert batch["action"].shape == (1, 4, 4, 8)
    assert batch["next", "reward"].shape == (1, 4, 1)
    assert batch["next", "info", "success"].dtype == torch.bool
    # max_episode_steps=8 with chunks of 4: every second macro-step ends an episode
    assert batch["next", "truncated"].reshape(-1).tolist() == [False, True, False, True]
    _, again = _scene_seeds(seed=3)
    assert torch.equal(seeds, again)
    _, other = _scene_seeds(seed=4)
    assert not torch.equal(seeds, other)


def test_bad_num_workers():
    with pytest.raises(ValueError, match="num_workers must be a positive int, got 0"):
        make_collector(ENV_FN, frames_per_batch=4, num_workers=0)
    with pytest.raises(ValueError, match="start_method='fork' hangs with SAPIEN"):
        make_collector(ENV_FN, frames_per_batch=4, num_workers=2, start_method="fork")


@pytest.mark.slow
def test_multisync_collector_two_workers():
    collector = make_collector(ENV_FN, frames_per_batch=8, total_frames=8, num_workers=2, seed=0)
    try:
        (batch,) = list(collector)
    finally:
        collector.shutdown()
    assert batch.shape == (2, 1, 4)
    seeds = batch["scene_seed"]
    assert not torch.equal(seeds[0], seeds[1])  # workers draw different scenes
    assert torch.multiprocessing.get_start_method() == "forkserver"


@pytest.mark.slow
def test_collect_random_example_runs():
    script = Path(__file__).parents[1] / "examples" / "collect_random.py"
    proc = subprocess.run(
        [
            sys.executable,
            str(script),
            "--task",
            "PushCube-v1",
            "--frames-per-batch",
            "8",
            "--batches",
            "2",
            "--action-chunk",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "16 macro-steps (32 control steps)" in proc.stdout
