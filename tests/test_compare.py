"""OPD vs PPO comparison (torchrl_wamopd.compare) at a tiny size on real ManiSkill."""

import json
import time
from pathlib import Path

import pytest

from torchrl_wamopd.compare import CompareConfig, log_budgets, run_comparison, steps_to_reach
from torchrl_wamopd.workflows import EVAL_SEED_BASE

RECIPES = Path(__file__).resolve().parents[1] / "experiments" / "recipes"

# 2 held-out seeds x 1 bank, 2-macro-step episodes; OPD rounds of 4 contexts
# (32 env steps at H = 8) screened on 2 scenes, PPO from scratch at 200 and 400 env steps.
TINY = dict(
    task="PushCube-v1",
    num_seeds=2,
    banks=(0,),
    max_macro_steps=2,
    wam_budgets=(32, 64),
    opd_trajectories=2,
    opd_contexts=4,
    opd_epochs=1,
    opd_batch_size=2,
    opd_calibration_trajectories=0,
    opd_screening_scenes=2,
    ppo_budgets=(200, 400),
    ppo_frames_per_batch=200,
    ppo_num_minibatches=4,
)
"""The tiny comparison in the flat layout of the earlier configs (it loads through
``CompareConfig.from_dict``, as old records do)."""


def tiny(**kw) -> CompareConfig:
    """:data:`TINY` with ``kw`` (flat fields or sections) over it."""
    return CompareConfig.from_dict({**TINY, **kw})


def _check_point(name, p, n_units):
    units = p["units"]
    assert len(units) == p["n_units"] == n_units, name
    k = sum(bool(u["success"]) for u in units)
    assert p["successes"] == k, name
    assert p["success_rate"] == pytest.approx(k / n_units), name
    assert 0.0 <= p["success_rate"] <= 1.0, name
    assert 0.0 <= p["ci_low"] <= p["success_rate"] <= p["ci_high"] <= 1.0, name
    assert {u["seed"] for u in units} == {EVAL_SEED_BASE, EVAL_SEED_BASE + 1}, name
    if name != "released":
        assert 0.0 <= p["vs_released"]["mcnemar_p"] <= 1.0, name


@pytest.mark.slow
def test_tiny_comparison_writes_complete_consistent_report(tmp_path):
    cfg = tiny()
    rec = run_comparison(cfg, out_dir=tmp_path, progress=False)

    for f in ("compare.json", "compare.md", "compare.png", "paired_all.json"):
        assert (tmp_path / f).is_file(), f
    assert (tmp_path / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "compare.json").read_text()) == json.loads(
        json.dumps(rec, default=str)
    )

    expected = {
        "opd_fixed@32",
        "opd_iterative@32",
        "opd_iterative@64",
        "ppo_student@32",
        "ppo_student@64",
        "ppo_scratch@200",
        "ppo_scratch@400",
    }
    assert set(rec["points"]) == expected
    assert set(rec["references"]) == {"teacher", "released"}
    n = 2
    for name, p in {**rec["references"], **rec["points"]}.items():
        _check_point(name, p, n)
    for name, p in rec["points"].items():
        assert p["env_steps"] == p["env_steps_train"] + p["env_steps_selection"], name
        assert p["train_wall_s"] >= 0 and p["eval_wall_s"] >= 0, name
        if p["method"].startswith("ppo"):
            assert p["env_steps"] == p["budget"], name  # no selection roll-outs
        else:
            # no calibration trajectories: training steps are the collected packages
            assert p["env_steps_train"] == p["budget"], name
            assert p["env_steps_selection"] > 0, name  # screening roll-outs are counted
    assert rec["points"]["ppo_scratch@400"]["env"] == "state"
    assert rec["points"]["ppo_scratch@400"]["policy_calls_per_episode"] == 2 * rec["chunk"]
    assert rec["pairing"]["wam_first_obs_equal"] and rec["pairing"]["scene_check"]["equal"]
    assert set(rec["steps_to_teacher"]) == {
        "opd_fixed",
        "opd_iterative",
        "ppo_student",
        "ppo_scratch",
    }
    assert set(rec["ratios"]) == {"opd_fixed/ppo_scratch", "opd_iterative/ppo_scratch"}
    assert set(rec["method_wall_s"]) == set(cfg.methods)

    md = (tmp_path / "compare.md").read_text()
    for p in {**rec["references"], **rec["points"]}.values():
        assert f"({p['successes']}/{p['n_units']})" in md
    for label in ("OPD, fixed package", "OPD, iterative", "PPO from scratch", "McNemar"):
        assert label in md
    assert "ratio opd_fixed / ppo_scratch" in md

    # a rerun skips every finished point (and builds no env for it)
    t0 = time.time()
    again = run_comparison(cfg, out_dir=tmp_path, progress=False)
    assert time.time() - t0 < 20
    assert {k: v["units"] for k, v in again["points"].items()} == {
        k: v["units"] for k, v in rec["points"].items()
    }
    # ... and refuses a different config in the same folder
    with pytest.raises(ValueError, match="another config"):
        run_comparison(tiny(num_seeds=3), out_dir=tmp_path)


def test_budget_helpers():
    assert log_budgets(200_000, 6, step=2000) == [2000, 6000, 14000, 32000, 80000, 200000]
    pts = [{"env_steps": 5, "success_rate": 0.5}, {"env_steps": 1, "success_rate": 0.0}]
    assert steps_to_reach(pts, 0.5) == {"reached": True, "env_steps": 5, "max_env_steps": 5}
    with pytest.raises(ValueError, match="linear"):
        CompareConfig(opd={"beta_schedule": "linear"})
    cfg = CompareConfig.from_dict({"opd_trajectories": 2, "opd_screening_scenes": 2})
    assert cfg.opd_config("fixed_package").screening.screening_seeds == (900_000, 900_001)
    assert CompareConfig(opd={"num_trajectories": 2}).opd_config(
        "iterative"
    ).screening.screening_seeds == tuple(range(900_000, 900_010))  # OPDConfig's 10 screening scenes
    with pytest.raises(ValueError, match="screening scenes"):
        CompareConfig.from_dict({"opd_screening_scenes": 0})
    with pytest.raises(ValueError, match="unknown methods"):
        CompareConfig(methods=("dagger",))


def test_opd_recipe_runs_what_wamopd_opd_runs():
    """``opd_recipe`` gives the OPD methods the recipe ``wamopd opd --recipe`` trains."""
    import argparse
    from dataclasses import replace

    from torchrl_wamopd.cli.flags import add_opd_arguments, opd_config_from_args
    from torchrl_wamopd.releases import release_card

    card = release_card("PushCube-v1")
    cfg = CompareConfig(task="PushCube-v1", opd_recipe="default").resolved(card)
    assert cfg.opd_recipe == "default" and cfg.opd.contexts == 960
    args = add_opd_arguments(argparse.ArgumentParser()).parse_args(
        ["--task", "PushCube-v1", "--out", "unused"]
    )
    opd = opd_config_from_args(args)  # the default recipe (one package of 960 contexts)
    assert args.recipe == "default"
    assert cfg.opd_config("fixed_package") == opd  # opd_fixed: the default, epochs its own
    it = cfg.opd_config("iterative", rounds=2)
    assert it == replace(opd, mode="iterative", rounds=2)  # the package's fields per round
    # the recipe's 48 trajectories stay on a 62-step horizon, as wamopd opd keeps them
    card62 = {**card, "task": "DrawSVG-v1"}
    card62["release_config"] = {**card["release_config"], "max_macro_steps": 62}
    d = CompareConfig(task="DrawSVG-v1", opd_recipe="default").resolved(card62)
    assert (d.opd.num_trajectories, d.opd.contexts) == (48, 960)
    assert CompareConfig().opd_config("fixed_package").epochs == 3  # the paper's, iterative section
    # the default's control arms are one package each, as the recipe under test
    from torchrl_wamopd.compare.points import one_package, opd_method_config

    off = opd_method_config(cfg, "off_policy_teacher", seed=0)
    assert off == replace(opd, collect=replace(opd.collect, context_source="teacher"))
    joint = opd_method_config(cfg, "opd_joint", seed=2)
    assert joint == replace(opd, seed=2, loss=replace(opd.loss, action_only=False))
    assert [one_package(cfg, m) for m in ("opd_fixed", "opd_iterative", "off_policy_demos")] == [
        True, False, True
    ]  # fmt: skip
    with pytest.raises(ValueError, match="'opd_action_only' would repeat 'opd_fixed'"):
        CompareConfig(opd_recipe="default", methods=("opd_fixed", "opd_action_only"))
    # a recipe file's own fields reach OPD (opd_overrides): label draws and shared noise
    k16 = json.loads((RECIPES / "shared_iter_k16.json").read_text())
    draw = CompareConfig(task="DrawSVG-v1", opd_recipe="default", opd=k16)
    draw = draw.resolved(card62).opd_config("iterative", 3)
    assert (draw.label.label_draws, draw.label.label_noise, draw.rounds) == (16, "shared", 3)
    assert (draw.num_trajectories, draw.contexts) == (3, 186)  # whole 62-step episodes
    assert draw.collect.beta_schedule == "none"  # the file's, not the default recipe's
    assert cfg.wam_rounds(8) == [1, 2]  # budgets in rounds of the recipe's 960 contexts
    with pytest.raises(ValueError, match=r"opd_recipe 'long_iter' is not a named recipe"):
        CompareConfig(opd_recipe="long_iter")  # an old name: now a recipe file
    with pytest.raises(ValueError, match=r"\['opd_lr', 'iterative_beta0'\] set"):
        CompareConfig.from_dict({"opd_recipe": "default", "opd_lr": 1e-3, "iterative_beta0": 0.3})
    with pytest.raises(KeyError, match="unknown OPDConfig fields"):
        CompareConfig(opd={"learning_rate": 1e-3})
    with pytest.raises(ValueError, match="eval_workers"):
        CompareConfig(eval_workers=0)
    # --refs-only: the references alone (methods may differ on a rerun of a folder)
    from torchrl_wamopd.cli.flags import add_compare_arguments, compare_config_from_args

    ref = add_compare_arguments(argparse.ArgumentParser()).parse_args(
        ["--refs-only", "--opd-recipe", "default", "--cache", "c", "--workers", "2"]
    )
    ref = compare_config_from_args(ref)
    assert (ref.methods, ref.opd_recipe, ref.cache_dir, ref.eval_workers) == ((), "default", "c", 2)


@pytest.mark.slow
def test_cached_references_and_parallel_evaluation_match_a_serial_run(tmp_path):
    """References come from ``cache_dir`` in a second run; 2 workers give the serial units."""
    cfg = tiny(methods=("ppo_scratch",), ppo_budgets=(200,))
    cache_dir = tmp_path / "cache"
    serial = run_comparison(
        replace_cfg(cfg, cache_dir=str(cache_dir)), out_dir=tmp_path / "a", progress=False
    )
    stored = _cached_outcomes(cache_dir)
    assert stored == 2 * 2  # teacher and released, 2 units each
    par = run_comparison(
        replace_cfg(cfg, cache_dir=str(cache_dir), eval_workers=2),
        out_dir=tmp_path / "b",
        progress=False,
    )
    assert _cached_outcomes(cache_dir) == stored
    assert not (tmp_path / "b" / "eval" / "teacher.json").exists()  # nothing ran for them
    for name in ("teacher", "released"):
        assert par["references"][name]["units"] == serial["references"][name]["units"]
    key = "ppo_scratch@200"
    assert par["points"][key]["units"] == serial["points"][key]["units"]


def _cached_outcomes(root):
    return sum(len(json.loads(f.read_text())) for f in root.rglob("*.json"))


def replace_cfg(cfg, **kw):
    from dataclasses import replace

    return replace(cfg, **kw)


def test_opd_points_deploy_the_student_at_its_acting_temperature():
    """``long_iter_act.json`` collects at noise scale 0.4, and ``wamopd compare`` evaluates
    its points at 0.4 (``long_iter.json``'s at 1, the default recipe's at the card's student
    temperature): the deployed policy is the one OPD trained on."""
    from pathlib import Path

    from torchrl_wamopd.compare.points import _OPDPoints
    from torchrl_wamopd.releases import Release, release_card

    release = Release.load("PushCube-v1")
    release.card = {**release.card, "deployment": {"student_noise_scale": 0.6}}
    card = release_card("PushCube-v1")
    scales = {}
    for recipe in ("long_iter", "long_iter_act", None):
        points = _OPDPoints.__new__(_OPDPoints)  # only what policy() reads
        fields = json.loads((RECIPES / f"{recipe}.json").read_text()) if recipe else None
        cfg = CompareConfig(task="PushCube-v1", opd_recipe="default", opd=fields)
        points.opd = cfg.resolved(card).opd_config("iterative", rounds=6)
        points.cmp = type("Cmp", (), {"adapted": staticmethod(lambda path, rank, alpha: release.student),
                                      "release": release})  # fmt: skip
        scales[recipe] = (
            points.opd.collect.act_noise_scale,
            points.policy(Path("unused"), 6).noise_scale,
        )
    assert scales == {"long_iter": (1.0, 1.0), "long_iter_act": (0.4, 0.4), None: (None, 0.6)}


def test_off_policy_methods_are_points_with_counted_env_steps(tmp_path):
    """``off_policy_teacher`` / ``off_policy_demos``: ``opd_iterative``'s run on the
    teacher's roll-outs / on fresh demonstrations, a point per budget, their env steps
    those the simulator ran for the contexts (the planner's and the replay's for demos)."""
    from torchrl_wamopd.compare.config import OFF_POLICY_METHODS

    cfg = tiny(methods=tuple(OFF_POLICY_METHODS), wam_budgets=(32,), num_seeds=1,
               opd_screen=False)  # fmt: skip
    rec = run_comparison(cfg, out_dir=tmp_path, progress=False)
    assert set(rec["points"]) == {"off_policy_teacher@32", "off_policy_demos@32"}
    for method, source in OFF_POLICY_METHODS.items():
        run = json.loads((tmp_path / "runs" / method / "config.json").read_text())
        assert run["collect"]["context_source"] == source
        assert (run["mode"], run["contexts"]) == ("iterative", 4)
        p = rec["points"][f"{method}@32"]
        assert p["env_steps"] == p["env_steps_train"] and p["env_steps_selection"] == 0
    assert rec["points"]["off_policy_teacher@32"]["env_steps"] == 32  # 4 contexts x H = 8
    # demos: at least the replayed macro-steps, plus the planner's own control steps
    assert rec["points"]["off_policy_demos@32"]["env_steps"] > 32
    md = (tmp_path / "compare.md").read_text()
    assert "off-policy distillation, teacher roll-outs" in md
    assert "off-policy distillation, demonstrations" in md
