"""PPO from scratch (torchrl_wamopd.baselines.ppo) on the real ManiSkill simulator, tiny budgets."""

import argparse
import csv
import math

import pytest
import torch

from torchrl_wamopd.baselines.ppo import PPOConfig, load_ppo_checkpoint, train_ppo
from torchrl_wamopd.cli.flags import add_ppo_arguments, ppo_config_from_args


def _tiny(**kw) -> PPOConfig:
    base = dict(
        task="PushCube-v1",
        total_frames=800,
        frames_per_batch=400,
        num_workers=1,
        num_minibatches=4,
        hidden=(64, 64),
        eval_every=1,
        eval_episodes=1,
        checkpoint_every=1,
        seed=0,
    )
    base.update(kw)
    return PPOConfig.from_dict(base)


def _adam_steps(ckpt) -> int:
    return int(next(iter(ckpt["optimizer"]["state"].values()))["step"])


def _csv_rows(path):
    with open(path) as f:
        return list(csv.reader(f))


def test_short_run_logs_finite_losses_and_checkpoints(tmp_path):
    out = tmp_path / "run"
    summary = train_ppo(_tiny(), out_dir=out, progress=False)
    assert summary["frames"] == summary["env_steps"] == 800 and summary["iterations"] == 2
    assert len(summary["history"]) == 2
    for row in summary["history"]:
        for key in ("train/loss_objective", "train/loss_critic", "train/kl_approx"):
            assert math.isfinite(row[key]), (key, row[key])
        # PushCube episodes last at most 50 steps: 400 frames finish several
        assert row["train/episodes"] >= 8
        assert 0.0 <= row["train/success_rate"] <= 1.0
        assert 0.0 <= row["eval/success_rate"] <= 1.0
    # the CSV logger wrote one (env-frames, value) row per iteration
    rows = _csv_rows(out / "logs" / "ppo" / "scalars" / "train" / "success_rate.csv")
    assert [int(r[0]) for r in rows] == [400, 800]
    assert (out / "logs" / "ppo" / "scalars" / "eval" / "return.csv").is_file()
    ckpt = load_ppo_checkpoint(out)  # weights_only=True
    assert ckpt["frames"] == ckpt["env_steps"] == 800 and ckpt["iteration"] == 2
    assert all(torch.isfinite(v).all() for v in ckpt["actor"].values())


@pytest.mark.slow
def test_resume_continues_from_checkpoint(tmp_path):
    out = tmp_path / "run"
    first = train_ppo(_tiny(total_frames=400), out_dir=out, progress=False)
    assert first["frames"] == 400
    ckpt1 = load_ppo_checkpoint(out)
    second = train_ppo(_tiny(total_frames=800), out_dir=out, resume=True, progress=False)
    assert second["frames"] == 800 and second["iterations"] == 2
    assert [row["frames"] for row in second["history"]] == [800.0]
    ckpt2 = load_ppo_checkpoint(out)
    # the optimiser continued: its step count adds up over both runs
    steps2 = int(second["history"][0]["train/update_steps"])
    assert _adam_steps(ckpt2) == _adam_steps(ckpt1) + steps2
    rows = _csv_rows(out / "logs" / "ppo" / "scalars" / "train" / "loss_critic.csv")
    assert [int(r[0]) for r in rows] == [400, 800]
    # nothing left to do: a second resume returns at once
    again = train_ppo(_tiny(total_frames=800), out_dir=out, resume=True, progress=False)
    assert again["history"] == [] and again["frames"] == 800
    with pytest.raises(ValueError, match="config differs"):
        train_ppo(_tiny(total_frames=800, lr=1e-3), out_dir=out, resume=True, progress=False)


def test_resume_without_checkpoint_names_path(tmp_path):
    with pytest.raises(ValueError, match="no PPO checkpoint"):
        train_ppo(_tiny(), out_dir=tmp_path / "empty", resume=True, progress=False)


def test_sparse_reward_is_success(tmp_path):
    summary = train_ppo(
        _tiny(total_frames=400, reward="sparse", eval_every=0), out_dir=tmp_path, progress=False
    )
    row = summary["history"][0]
    # sparse return of an episode = 1 if it succeeded, else 0
    assert row["train/episode_return"] == pytest.approx(row["train/success_rate"])


def test_cli_helpers_round_trip():
    parser = add_ppo_arguments(argparse.ArgumentParser())
    args = parser.parse_args(["--task", "PickCube-v1", "--frames", "4321", "--reward", "sparse"])
    cfg = ppo_config_from_args(args)
    assert (cfg.task, cfg.total_frames, cfg.reward) == ("PickCube-v1", 4321, "sparse")
    assert (
        cfg.update.gamma == 0.8
        and cfg.update.gae_lambda == 0.9
        and cfg.control_mode == "pd_joint_delta_pos"
    )


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="frames_per_batch"):
        PPOConfig(frames_per_batch=1001, num_workers=2)
    with pytest.raises(KeyError, match="bogus"):
        PPOConfig.from_dict({"bogus": 1})


@pytest.mark.slow
def test_two_cpu_env_processes(tmp_path):
    summary = train_ppo(_tiny(num_workers=2), out_dir=tmp_path, progress=False)
    assert summary["frames"] == 800
    assert all(math.isfinite(r["train/loss_objective"]) for r in summary["history"])


def test_success_flag_is_a_snapshot_not_a_view_of_env_state():
    from torchrl_wamopd.baselines.ppo import make_ppo_env

    env = make_ppo_env(_tiny())
    td = env.rand_step(env.reset())
    flag = td["next", "info", "success"]
    state = env.base_env._success
    assert flag.untyped_storage().data_ptr() != state.untyped_storage().data_ptr()
    env.close()


@pytest.mark.slow
def test_same_seed_same_run(tmp_path):
    cfg = _tiny(total_frames=400, eval_every=0, eval_episodes=0)
    a = train_ppo(cfg, out_dir=tmp_path / "a", progress=False)["history"][0]
    b = train_ppo(cfg, out_dir=tmp_path / "b", progress=False)["history"][0]
    for key in ("train/episode_return", "train/loss_objective", "train/loss_critic"):
        assert a[key] == b[key], key
