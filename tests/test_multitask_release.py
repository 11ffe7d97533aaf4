"""Multi-task pairs on real ManiSkill: the task one-hot in env and demos, the release, its card."""

import json

import pytest
import torch

from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.releases import Release
from torchrl_wamopd.trainers.release import ReleaseConfig, release
from torchrl_wamopd.trainers.release_multitask import EPISODE_STRIDE, load_multitask_demos
from torchrl_wamopd.transforms import make_wam_env
from torchrl_wamopd.transforms.task_identity import TaskIdentity, append_task_identity

TASKS = ("PushCube-v1", "PullCube-v1")
TINY = dict(task=TASKS[0], tasks=TASKS, num_demos=2, codec_hidden=4, codec_epochs=1, num_blocks=1,
            width=32, num_heads=2, augment_copies=1, teacher_steps=4, teacher_batch_size=4,
            teacher_video_steps=2, teacher_action_steps=2, student_steps=2, student_batch_size=4,
            screening_seeds=(900_000,), temperature_seeds=(900_100,), noise_scales=(1.0, 0.0),
            max_macro_steps=2)  # fmt: skip


def _cfg(**kw):
    base = dict(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                proprio_dim=18)  # fmt: skip
    return WAMConfig(**{**base, **kw})


def test_wam_config_tasks_are_checked():
    assert _cfg(task_cond_dim=5, tasks=list(TASKS)).tasks == TASKS
    with pytest.raises(ValueError, match="two or more distinct"):
        _cfg(task_cond_dim=5, tasks=["PushCube-v1", "PushCube-v1"])
    with pytest.raises(TypeError, match="list of task ids"):
        _cfg(task_cond_dim=5, tasks="PushCube-v1")
    with pytest.raises(ValueError, match="cannot hold the one-hot of 2 tasks"):
        _cfg(task_cond_dim=1, tasks=list(TASKS))


def test_release_config_tasks_are_checked():
    assert ReleaseConfig(task=TASKS[0], tasks=list(TASKS)).tasks == TASKS
    assert ReleaseConfig(task=TASKS[0], tasks=TASKS).model_config(task_cond_dim=5).tasks == TASKS
    with pytest.raises(ValueError, match="must be the first of tasks"):
        ReleaseConfig(task="PullCube-v1", tasks=TASKS)
    with pytest.raises(ValueError, match="two or more distinct"):
        ReleaseConfig(task=TASKS[0], tasks=[TASKS[0]])
    cfg = ReleaseConfig(task=TASKS[0], tasks=TASKS)
    assert ReleaseConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_env_appends_the_tasks_one_hot_and_refuses_other_tasks():
    cfg = _cfg(task_cond_dim=5, tasks=TASKS)
    for i, task in enumerate(TASKS):
        env = make_wam_env(task, codec=FrameAutoencoder(), config=cfg, max_macro_steps=2)
        td = env.rand_step(env.reset(seed=0))
        want = torch.zeros(5)
        want[3 + i] = 1
        assert torch.equal(td["task_cond"][0], want) and torch.equal(
            td["next", "task_cond"][0], want
        )
        assert env.observation_spec["task_cond"].shape[-1] == 5
        env.close()
    with pytest.raises(
        ValueError, match="'PickCube-v1' is not one of the multi-task model's tasks"
    ):
        make_wam_env("PickCube-v1", codec=FrameAutoencoder(), config=cfg)
    with pytest.raises(ValueError, match="the model expects task_cond_dim=6"):
        make_wam_env(
            "PushCube-v1", codec=FrameAutoencoder(), config=_cfg(task_cond_dim=6, tasks=TASKS)
        )
    single = make_wam_env("PushCube-v1", codec=FrameAutoencoder(), config=_cfg())
    assert single.reset(seed=0)["task_cond"].shape[-1] == 3  # a single-task model: unchanged
    single.close()


def test_demos_and_env_carry_the_same_identity():
    from tensordict import TensorDict

    td = TensorDict({"task_cond": torch.zeros(4, 3)}, [4])
    a = append_task_identity(td.clone(), "PullCube-v1", TASKS)["task_cond"]
    b = TaskIdentity("PullCube-v1", TASKS)(td.clone())["task_cond"]
    assert torch.equal(a, b)
    with pytest.raises(KeyError, match="no 'cond' entry"):
        append_task_identity(td, "PullCube-v1", TASKS, key="cond")


@pytest.mark.slow
def test_multitask_release_is_judged_per_task(tmp_path):
    cfg = ReleaseConfig(**TINY)
    demos, meta = load_multitask_demos(cfg, tmp_path / "demos", progress=False)
    band = demos["episode"] // EPISODE_STRIDE
    assert sorted(band.unique().tolist()) == [0, 1] and set(meta["tasks"]) == set(TASKS)
    assert torch.equal(demos["task_cond"][band == 1][:, 3:], torch.tensor([[0.0, 1.0]]).expand(
        int((band == 1).sum()), 2))  # fmt: skip
    card = release(cfg, out_dir=tmp_path / "rel", demos_dir=tmp_path / "demos", progress=False,
                   command="test")  # fmt: skip
    assert card["tasks"] == list(TASKS) and card["model_config"]["task_cond_dim"] == 5
    s = card["screening"]  # pooled: both tasks' units
    assert s["units"] == 2 and s["teacher_successes"] == sum(
        card["per_task"][t]["screening"]["teacher_successes"] for t in TASKS)  # fmt: skip
    assert card["data"]["per_task_demos"] == {t: 2 for t in TASKS}
    for t in TASKS:
        e = card["per_task"][t]
        assert e["screening"]["units"] == 1 and set(e["plan_diagnostics"]) >= {"teacher", "student"}
        assert (
            card["teacher_gate"]["checks"][f"{t}: success"]
            == e["teacher_gate"]["checks"]["success"]
        )
    assert card["teacher_gate"]["passed"] == all(card["per_task"][t]["teacher_gate"]["passed"]
                                                 for t in TASKS)  # fmt: skip
    dep = card["deployment"]
    assert dep["units"] == 2 and set(dep["per_task"]) == set(TASKS)
    for who in ("teacher", "student"):  # one scale per model, over both tasks' units
        total = {s: sum(dep["per_task"][t][who][s] for t in TASKS) for s in ("1", "0")}
        assert dep["successes"][who] == total
    md = (tmp_path / "rel" / "card.md").read_text()
    assert md.startswith("# Released multi-task WAM pair: PushCube-v1 + PullCube-v1")
    assert "## Per task (2 tasks" in md
    rel = Release.load(tmp_path / "rel")
    assert rel.tasks == list(TASKS) and rel.student.config.tasks == TASKS
    env = rel.env_fn(task="PullCube-v1", max_macro_steps=1)()
    assert env.reset(seed=3)["task_cond"][0, 3:].tolist() == [0.0, 1.0]
    env.close()
    with pytest.raises(ValueError, match="its card is for the tasks"):
        Release(student=rel.student, teacher=rel.teacher, codec=rel.codec, card=rel.card,
                task="PickCube-v1")  # fmt: skip
    # wamopd eval: every task of the pair in one command, each task reported on its own
    from torchrl_wamopd.cli import main
    from torchrl_wamopd.evaluation import PairedResult

    out = tmp_path / "eval"
    assert main(["eval", "--release", str(tmp_path / "rel"), "--seeds", "1", "--banks", "0",
                 "--max-macro-steps", "1", "--out", str(out)]) == 0  # fmt: skip
    result = PairedResult.from_json(out / "paired.json")
    assert result.tasks == list(TASKS)
    with pytest.raises(ValueError, match="tasks are never pooled"):
        result.success_rate("teacher")
    md = (out / "paired.md").read_text()
    assert all(t in md for t in TASKS)
    strips = sorted(p.name for p in (out / "plan_strips").glob("*.png"))
    assert all(any(t in name for name in strips) for t in TASKS), strips  # every task's strips
    # a single task's stage command refuses the pair's config, naming what to run instead
    with pytest.raises(ValueError, match=r"runs one task's stage.*tasks=.*wamopd release"):
        main(["train-codec", "--config", str(tmp_path / "rel" / "release_config.json"),
              "--out", str(tmp_path / "stage")])  # fmt: skip
    assert not (tmp_path / "stage").exists()
    assert main(["eval", "--release", str(tmp_path / "rel"), "--tasks", "PullCube-v1", "--seeds", "1",
                 "--banks", "0", "--max-macro-steps", "1", "--out", str(tmp_path / "e2")]) == 0  # fmt: skip
    assert PairedResult.from_json(tmp_path / "e2" / "paired.json").tasks == ["PullCube-v1"]
    # the held-out checks go into the card per task (experiments/releases_gen2/card_heldout.py)
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "releases_gen2" / "card_heldout.py"
    spec = importlib.util.spec_from_file_location("mt_card_heldout", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    bench = Path(__file__).resolve().parents[1] / "benchmarks" / "plan_diagnostics.py"
    spec_b = importlib.util.spec_from_file_location("mt_plan_diagnostics", bench)
    plan = importlib.util.module_from_spec(spec_b)
    spec_b.loader.exec_module(plan)
    assert plan.main(["--release", str(tmp_path / "rel"), "--seeds", "1",
                      "--json", str(tmp_path / "plan.json")]) == 0  # fmt: skip
    diags = json.loads((tmp_path / "plan.json").read_text())
    assert [d["task"] for d in diags] == list(TASKS)  # one entry per task of the pair
    (tmp_path / "plan_one.json").write_text(json.dumps(diags[:1]))  # a stale file: one task only
    with pytest.raises(ValueError, match=r"holds no diagnostics of \['PullCube-v1'\]"):
        mod.main([str(tmp_path / "rel"), str(out), str(tmp_path / "plan_one.json")])
    mod.main([str(tmp_path / "rel"), str(out), str(tmp_path / "plan.json")])
    card = json.loads((tmp_path / "rel" / "card.json").read_text())
    for t in TASKS:
        held = card["per_task"][t]["heldout"]
        assert held["units"] == 1 and held["success"]["teacher"] == result.success_rate(
            "teacher", task=t
        )
        assert held["plan_diagnostics"]["teacher"]["contexts"] >= 1
    assert "heldout" not in card and "### PullCube-v1" in (tmp_path / "rel" / "card.md").read_text()
    # OPD on one task of the pair: rolls out in that task's env, with its one-hot
    from torchrl_wamopd.trainers import OPDConfig
    from torchrl_wamopd.workflows import opd_from_release

    opd = OPDConfig(task="PullCube-v1", mode="iterative", rounds=1, epochs=1, num_trajectories=1,
                    contexts=2, batch_size=2, screening_seeds=(), calibration_trajectories=0,
                    grad_interaction_every=0)  # fmt: skip
    adapted, summary = opd_from_release(opd, out_dir=tmp_path / "opd", release_path=tmp_path / "rel",
                                        progress=False, screen=False)  # fmt: skip
    assert adapted.config.tasks == TASKS and (tmp_path / "opd" / "checkpoints").exists()


def test_retention_table_reads_each_task_and_the_margin(tmp_path):
    """The retention protocol's analysis on a synthetic two-task record (no simulator)."""
    import importlib.util
    import random
    from pathlib import Path

    from torchrl_wamopd.evaluation.result import PairedResult

    rng = random.Random(0)
    policies = ["teacher", "released", "opd_s0", "opd_s1", "opd_s2"]
    rates = {
        "PushCube-v1": [0.85, 0.6, 0.85, 0.85, 0.85],
        "PullCube-v1": [0.99, 0.97, 0.97, 0.97, 0.97],
    }
    units = []
    for task, p in rates.items():
        for seed in range(40):
            for bank in (0, 1):
                base = rng.random()
                units.append({"task": task, "seed": seed, "bank": bank, "outcomes": {
                    n: {"success": base < q} for n, q in zip(policies, p)}})  # fmt: skip
    result = PairedResult(
        {"policies": policies, "reference": "released", "tasks": list(rates)}, units
    )
    (tmp_path / "e").mkdir()
    result.to_json(tmp_path / "e" / "paired.json")
    path = (
        Path(__file__).resolve().parents[1]
        / "experiments/releases_gen2/multitask/retention_table.py"
    )
    spec = importlib.util.spec_from_file_location("retention_table", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main([str(tmp_path / "e")])
    push = out["tasks"]["PushCube-v1"]["mean_vs_released"]
    assert out["gain_shown"] and push["difference"] > 0.2  # 0.85 vs 0.6 on the same draws
    pull = out["tasks"]["PullCube-v1"]["mean_vs_released"]
    assert pull["difference"] == 0 and out["retained"] == {"PullCube-v1": True}
    assert json.loads((tmp_path / "e" / "retention_table.json").read_text())["margin"] == -0.03
    for u in units:  # OPD now forgets a tenth of PullCube-v1's successes: not retained
        if u["task"] == "PullCube-v1" and u["seed"] % 5 == 0:
            for n in ("opd_s0", "opd_s1", "opd_s2"):
                u["outcomes"][n]["success"] = False
    PairedResult({"policies": policies, "reference": "released", "tasks": list(rates)},
                 units).to_json(tmp_path / "e" / "paired.json")  # fmt: skip
    assert mod.main([str(tmp_path / "e")])["retained"] == {"PullCube-v1": False}
