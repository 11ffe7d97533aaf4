"""CompareConfig's sections, its flat predecessor, and the two methods of the control rows."""

import dataclasses
import json

import pytest

from tests.test_compare import TINY, tiny
from torchrl_wamopd.baselines import PPOConfig, StudentPPOConfig
from torchrl_wamopd.compare import METHODS, CompareConfig, run_comparison
from torchrl_wamopd.compare.points import POINT_LOOPS, _DistillFinetunePoints


@pytest.mark.parametrize("cls", [CompareConfig, PPOConfig, StudentPPOConfig])
def test_configs_have_at_most_15_top_level_fields(cls):
    assert len(dataclasses.fields(cls)) <= 15


def test_nested_config_round_trips_through_json():
    cfg = CompareConfig(
        train_seeds=(0, 3),
        opd_recipe="default",
        opd={"lr": 1e-4, "label_draws": 2, "label_noise": "shared"},
        ppo_student={"reward": "sparse", "update": {"lr": 5e-4}},
        ppo_scratch={"frames_per_batch": 400},
        training={"wam_budgets": (64,), "ppo_points": 2},
    )
    data = json.loads(json.dumps(cfg.to_dict()))
    assert data["schema"] == "torchrl_wamopd.compare_config/v2"
    assert (
        data["opd"]["contexts"] == 960 and data["opd"]["optim"]["lr"] == 1e-4
    )  # the recipe, overridden
    assert data["ppo_student"]["lr"] == 5e-4 and data["ppo_student"]["reward"] == "sparse"
    assert CompareConfig.from_dict(data) == cfg
    assert cfg.opd.seed == cfg.ppo_student.seed == cfg.ppo_scratch.seed == 0
    assert cfg.opd_config("iterative", 2, seed=3).seed == 3


def test_old_flat_config_loads_into_the_same_nested_values():
    old = CompareConfig.from_dict(TINY)
    assert (old.opd.contexts, old.opd.num_trajectories, old.opd.optim.batch_size) == (4, 2, 2)
    assert old.opd.screening.calibration_trajectories == 0
    assert old.opd.screening.screening_seeds == (900_000, 900_001)
    assert old.training.wam_budgets == (32, 64) and old.training.opd_fixed_epochs == 1
    assert old.ppo_scratch.frames_per_batch == 200 and old.ppo_scratch.update.num_minibatches == 4
    assert old.training.ppo_budgets == (200, 400)
    assert CompareConfig.from_dict(old.to_dict()) == old
    fixed = old.opd_config("fixed_package")
    assert (fixed.mode, fixed.epochs, fixed.collect.beta_schedule) == ("fixed_package", 1, "none")
    it = old.opd_config("iterative", 2)
    assert (it.epochs, it.collect.beta_schedule, it.collect.beta0, it.optim.lr) == (
        1,
        "exponential",
        0.5,
        2e-5,
    )
    # a recipe: overrides are the section's fields over it
    rec = CompareConfig.from_dict({"opd_overrides": {"act_noise_scale": 0.4}, "seed": 2,
                                   "ppo_student_lr": 3e-5, "ppo_frames": 8000})  # fmt: skip
    assert (rec.opd_recipe, rec.opd.contexts, rec.opd.collect.act_noise_scale) == (
        "default",
        960,
        0.4,
    )
    assert rec.train_seeds == (2,) and rec.ppo_student.update.lr == 3e-5
    assert rec.ppo_scratch.total_frames == 8000 and rec.training.opd_fixed_epochs is None
    with pytest.raises(KeyError, match="bogus"):
        CompareConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="schema"):
        CompareConfig.from_dict({"schema": "torchrl_wamopd.compare_config/v9"})


def test_new_methods_are_constructed():
    assert {"opd_action_only", "distill_then_finetune"} <= set(METHODS) <= set(POINT_LOOPS)
    cfg = tiny(methods=("opd_action_only", "distill_then_finetune"))
    assert cfg.opd_config("iterative", 2, action_only=True).loss.action_only
    assert [_DistillFinetunePoints.split(r) for r in (1, 2, 4)] == [(1, 0), (1, 1), (2, 2)]
    ppo = cfg.student_ppo_config(8, init_adapters="a.safetensors", lora_alpha=16.0)
    assert (ppo.init_adapters, ppo.lora_alpha, ppo.eval_at_start) == ("a.safetensors", 16.0, False)
    with pytest.raises(ValueError, match="train_seeds has repeats"):
        CompareConfig(train_seeds=(1, 1))


def test_joint_and_action_only_arms_are_the_one_the_recipe_is_not():
    # an action-only section: its other arm is opd_joint, and opd_action_only (which would
    # run opd_iterative again) is refused with the arm to use instead
    ao = {"action_only": True}
    cfg = CompareConfig(opd=ao, methods=("opd_iterative", "opd_joint"))
    assert cfg.opd.loss.action_only and "opd_joint" in METHODS and "opd_joint" in POINT_LOOPS
    with pytest.raises(
        ValueError, match="'opd_action_only' would repeat 'opd_iterative'.*'opd_joint'"
    ):
        CompareConfig(opd=ao, methods=("opd_iterative", "opd_action_only"))
    # the default recipe is an action-only package: the arm would repeat opd_fixed
    with pytest.raises(ValueError, match="'opd_action_only' would repeat 'opd_fixed'"):
        CompareConfig(opd_recipe="default", methods=("opd_fixed", "opd_action_only"))
    with pytest.raises(
        ValueError, match="'opd_joint' would repeat 'opd_iterative'.*'opd_action_only'"
    ):
        CompareConfig(methods=("opd_iterative", "opd_joint"))  # COMPARE_OPD: the joint loss
    from torchrl_wamopd.compare.report import LABELS

    assert "joint" in LABELS["opd_joint"]


@pytest.mark.slow
def test_action_only_and_distill_then_finetune_run_end_to_end(tmp_path):
    """Two seeds, one 64-env-step budget (2 OPD rounds of 4 contexts at H = 8): the
    action-only run, and 1 OPD round then 1 round's worth of PPO from its adapters."""
    cfg = tiny(methods=("opd_action_only", "distill_then_finetune"), wam_budgets=(64,),
               num_seeds=1, opd_screen=False, train_seeds=(0, 1))  # fmt: skip
    rec = run_comparison(cfg, out_dir=tmp_path, progress=False)
    keys = {f"{m}@64/s{s}" for m in cfg.methods for s in (0, 1)}
    assert set(rec["points"]) == keys
    for s in (0, 1):
        run = json.loads((tmp_path / "runs/opd_action_only" / f"seed{s}/config.json").read_text())
        assert run["loss"]["action_only"] and run["seed"] == s
        p = rec["points"][f"distill_then_finetune@64/s{s}"]
        assert p["opd_rounds"] == 1 and p["env_steps_ppo"] == 32
        assert p["env_steps"] == p["env_steps_train"] == 32 + 32
        assert p["train_seed"] == s
    assert set(rec["seed_means"]) == {f"{m}@64" for m in cfg.methods}
    md = (tmp_path / "compare.md").read_text()
    assert "Mean over training seeds" in md and "(seed 1)" in md
