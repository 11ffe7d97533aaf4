"""End to end at reduced size on real ManiSkill: release -> quickstart report; packaged releases."""

import json
from dataclasses import asdict

import pytest

from torchrl_wamopd.cli import main
from torchrl_wamopd.models import CodecConfig, WAMConfig
from torchrl_wamopd.releases import Release
from torchrl_wamopd.trainers.release import RELEASED_ROOT, ReleaseConfig, load_released, release
from torchrl_wamopd.workflows import quickstart

TINY = dict(
    task="PushCube-v1",
    num_demos=2,
    codec_hidden=4,
    codec_epochs=1,
    num_blocks=1,
    width=32,
    num_heads=2,
    augment_copies=1,
    teacher_steps=4,
    teacher_batch_size=4,
    teacher_video_steps=2,
    teacher_action_steps=2,
    student_steps=2,
    student_batch_size=4,
    screening_seeds=(900_000,),
    temperature_seeds=(900_100, 900_101),
    noise_scales=(1.0, 0.0),
    max_macro_steps=2,
)


@pytest.mark.slow
def test_release_then_quickstart_writes_a_complete_report(tmp_path):
    cfg = ReleaseConfig(**TINY)
    card = release(cfg, out_dir=tmp_path / "rel", progress=False, command="test")
    for f in ("card.json", "card.md", "codec", "teacher", "student"):
        assert (tmp_path / "rel" / f).exists(), f
    assert card["data"]["demos"] == 2 and card["screening"]["units"] == 1
    loaded = Release.load(tmp_path / "rel")
    student, teacher = loaded.student, loaded.teacher
    assert loaded.card == json.loads((tmp_path / "rel" / "card.json").read_text())
    assert loaded.task == "PushCube-v1" and loaded.horizon == TINY["max_macro_steps"]
    assert student.sampler == "consistency" and teacher.sampler == "euler"
    assert teacher.config.history_actions is False  # the release recipe masks past chunks
    for who in ("teacher", "student"):
        rel = card["input_reliance"][who]
        assert set(rel) == {"none", "shuffle_frames", "zero_past_actions", "shuffle_proprio",
                            "zero_plan"}  # fmt: skip
        # past actions are masked out, so zeroing them changes nothing
        assert rel["zero_past_actions"] == pytest.approx(rel["none"], abs=1e-5)
    assert "Input reliance" in (tmp_path / "rel" / "card.md").read_text()
    # the video-first diagnostics of both models, from the screening roll-outs
    assert teacher.config.plan_residual is True
    for who in ("teacher", "student"):
        d = card["plan_diagnostics"][who]
        assert d["contexts"] >= 1 and d["copy_mse"] > 0
        assert d["ratio"] == pytest.approx(d["plan_mse"] / d["copy_mse"], rel=1e-3)
        assert d["reliance"]["contexts"] == d["contexts"]
    assert "Video plan diagnostics" in (tmp_path / "rel" / "card.md").read_text()
    # the release rule: each model's temperature chosen on its own units, and the gate
    dep = card["deployment"]
    assert dep["units"] == 2 and dep["seeds"] == [900_100, 900_101]
    for who in ("teacher", "student"):
        by_scale = {float(k): v for k, v in dep["successes"][who].items()}
        assert set(by_scale) == {1.0, 0.0} and all(0 <= v <= 2 for v in by_scale.values())
        best = max(by_scale, key=lambda s: (by_scale[s], s))
        assert dep[f"{who}_noise_scale"] == best == loaded.noise_scale(who)
        assert loaded.policy(who).noise_scale == best
    gate = card["teacher_gate"]
    assert set(gate["checks"]) == {"success", "plan_copy", "plan_reliance"}
    assert gate["checks"]["plan_reliance"]["value"] == pytest.approx(
        card["plan_diagnostics"]["teacher"]["reliance"]["other_plan_ratio"] ** 0.5, abs=1e-3
    )
    assert "Deployment temperatures" in (tmp_path / "rel" / "card.md").read_text()

    # a rerun with another student budget keeps codec and teacher, retrains the student
    before = {d: (tmp_path / "rel" / d / f).read_bytes()
              for d, f in (("codec", "codec.safetensors"), ("teacher", "model.safetensors"),
                           ("student", "model.safetensors"))}  # fmt: skip
    card2 = release(ReleaseConfig(**{**TINY, "student_steps": 3, "student_lr": 1e-3}),
                    out_dir=tmp_path / "rel", progress=False, command="test")  # fmt: skip
    after = {d: (tmp_path / "rel" / d / f).read_bytes()
             for d, f in (("codec", "codec.safetensors"), ("teacher", "model.safetensors"),
                          ("student", "model.safetensors"))}  # fmt: skip
    assert after["codec"] == before["codec"] and after["teacher"] == before["teacher"]
    assert after["student"] != before["student"]
    assert card2["release_config"]["student"]["student_steps"] == 3

    out = tmp_path / "qs"
    summary = quickstart(
        "PushCube-v1",
        out_dir=out,
        num_seeds=1,
        banks=(0, 1),
        release_path=tmp_path / "rel",
        opd_overrides=dict(
            contexts=4,
            num_trajectories=2,
            epochs=1,
            batch_size=2,
            screening_seeds=(),
            calibration_trajectories=0,
        ),
        max_macro_steps=2,
        progress=False,
    )
    assert set(summary["success"]) == {"teacher", "released", "opd"}
    # every policy at its deployment temperature: the card's, and OPD's collection scale
    student_scale = loaded.noise_scale("student")
    assert summary["noise_scales"] == {
        "teacher": loaded.noise_scale("teacher"),
        "released": student_scale,
        "opd": student_scale,
    }
    assert summary["units"] == 2
    report = out / "report"
    for f in ("paired.json", "paired.md", "paired.png"):
        assert (report / f).stat().st_size > 100, f
    assert list((report / "plan_strips").glob("*.png")), "no plan strips"
    md = (report / "paired.md").read_text()
    assert "released" in md and "opd" in md
    assert json.loads((out / "summary.json").read_text())["task"] == "PushCube-v1"
    assert (out / "opd" / "selected" / "adapters.safetensors").exists()


@pytest.mark.parametrize(
    "task", sorted(p.name for p in RELEASED_ROOT.glob("*") if (p / "card.json").exists())
)
def test_packaged_release_loads_and_matches_its_card(task):
    rel = Release.load(task)
    student, teacher, codec, card = rel.student, rel.teacher, rel.codec, rel.card
    assert rel.name == task and card["task"] == rel.task == rel.tasks[0]
    # a card older than a model field has no entry for it: the field's default applies
    model_config = json.loads(json.dumps({**asdict(WAMConfig()), **card["model_config"]}))
    as_json = [json.loads(json.dumps(asdict(m.config))) for m in (teacher, student)]  # (tuples)
    assert as_json == [model_config, model_config]
    assert set(card["model_config"]) <= set(asdict(teacher.config))
    # a card older than a codec field has no entry for it: the field's default applies
    assert asdict(codec.config) == {**asdict(CodecConfig()), **card["codec_config"]}
    assert set(card["codec_config"]) <= set(asdict(codec.config))
    rc = ReleaseConfig.from_dict(card["release_config"])
    assert rc.camera_fov == codec.config.camera_fov
    assert rc.task == rel.task and list(rc.tasks or [rc.task]) == rel.tasks
    assert rc.model.history_actions == teacher.config.history_actions
    s = card["screening"]
    assert s["units"] == len(s["seeds"]) * len(s["banks"]) * len(rel.tasks)  # (pooled over tasks)
    assert 0.0 <= s["student_success"] <= 1.0 and 0.0 <= s["teacher_success"] <= 1.0


def test_cli_help_for_every_subcommand(capsys):
    for cmd in ("demos", "train-codec", "train-teacher", "distill-student", "release", "opd",
                "eval", "quickstart", "ppo", "ppo-student"):  # fmt: skip
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        assert e.value.code == 0
        assert "usage" in capsys.readouterr().out


def test_missing_release_names_the_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.*card.json"):
        Release.load(tmp_path / "nothing")
    with pytest.raises(FileNotFoundError, match="nothing.*card.json"):  # the kept wrapper
        load_released(path=tmp_path / "nothing")


def test_teacher_proprio_noise_is_fresh_per_minibatch_and_leaves_the_data():
    import torch
    from tensordict import TensorDict

    from torchrl_wamopd.trainers.release import _train_loop

    data = TensorDict({"proprio": torch.zeros(64, 3)}, batch_size=[64])
    weight = torch.nn.Parameter(torch.zeros(()))
    seen = []

    def loss_fn(batch):
        seen.append(batch["proprio"].clone())
        return {"loss_x": (weight - 1) ** 2}

    std = torch.tensor([0.0, 1.0, 4.0])
    _train_loop(loss_fn, [weight], data, steps=50, batch_size=32, lr=1e-3, seed=0, desc="t",
                progress=False, proprio_noise=std)  # fmt: skip
    noise = torch.stack(seen)  # [50, 32, 3]
    assert torch.equal(data["proprio"], torch.zeros(64, 3))  # the stored contexts are untouched
    torch.testing.assert_close(noise.std(dim=(0, 1)), std, atol=0.1, rtol=0.05)
    assert not torch.equal(noise[0], noise[1])  # fresh draws every step
    seen.clear()
    _train_loop(loss_fn, [weight], data, steps=2, batch_size=32, lr=1e-3, seed=0, desc="t",
                progress=False)  # fmt: skip
    assert all(torch.equal(p, torch.zeros(32, 3)) for p in seen)  # off by default
    seen.clear()
    fill = torch.tensor([7.0, 8.0, 9.0])
    _train_loop(loss_fn, [weight], data, steps=40, batch_size=32, lr=1e-3, seed=0, desc="t",
                progress=False, proprio_dropout=(0.25, fill))  # fmt: skip
    dropped = torch.stack(seen).eq(fill).all(-1)  # [40, 32]: whole contexts replaced
    assert torch.stack(seen)[~dropped].eq(0).all()
    assert abs(dropped.float().mean().item() - 0.25) < 0.05
    assert torch.equal(data["proprio"], torch.zeros(64, 3))


def test_release_config_without_newer_fields_loads_with_defaults():
    old = ReleaseConfig().flat_dict()  # the flat layout of the cards before sections
    # a card written before the fields existed
    del old["proprio_noise"], old["proprio_dropout"], old["first_chunk_weight"]
    del old["demo_max_steps"]
    cfg = ReleaseConfig.from_dict(old)
    assert cfg.teacher.proprio_noise == 0.0 and cfg.teacher.proprio_dropout == 0.0
    assert cfg.teacher.first_chunk_weight == 1.0 and cfg.demos.demo_max_steps == 400


def test_demos_of_other_settings_are_refused_not_reused(tmp_path):
    from torchrl_wamopd.trainers.release import load_demo_data

    meta = dict(task="DrawSVG-v1", num_episodes=150, action_chunk=8, image_size=64,
                camera_fov=None, max_steps=400)  # fmt: skip
    (tmp_path / "demos.json").write_text(json.dumps(meta))
    cfg = ReleaseConfig(task="DrawSVG-v1", demo_max_steps=600)
    with pytest.raises(ValueError, match=r"have max_steps=400, config wants 600"):
        load_demo_data(cfg, tmp_path)
    with pytest.raises(ValueError, match=r"have task='DrawSVG-v1', config wants 'PushCube-v1'"):
        load_demo_data(ReleaseConfig(), tmp_path)


def test_release_config_rejects_bad_proprio_augmentation():
    with pytest.raises(ValueError, match="proprio_dropout=1.5"):
        ReleaseConfig(proprio_dropout=1.5)
    with pytest.raises(ValueError, match="proprio_noise=-0.1"):
        ReleaseConfig(proprio_noise=-0.1)
    with pytest.raises(ValueError, match="first_chunk_weight=0"):
        ReleaseConfig(first_chunk_weight=0)
    with pytest.raises(ValueError, match="demo_max_steps=0"):
        ReleaseConfig(demo_max_steps=0)


def test_first_chunk_weight_oversamples_macro_step_zero(monkeypatch):
    import importlib

    import torch
    from tensordict import TensorDict

    from torchrl_wamopd.models import WAMConfig

    rel = importlib.import_module("torchrl_wamopd.trainers.release")
    n = 40  # 4 episodes of 10 macro-steps: a tenth of the contexts are first chunks
    contexts = TensorDict({
        ("history", "latents"): torch.zeros(n, 2, 2, 2, 2), ("history", "actions"): torch.zeros(n, 2, 1, 2),
        ("history", "mask"): torch.ones(n, 2, dtype=torch.bool), "proprio": torch.randn(n, 3),
        "task_cond": torch.zeros(n, 3), ("target", "video_plan"): torch.zeros(n, 1, 2, 2, 2),
        ("target", "action_chunk"): torch.randn(n, 1, 2), "macro_step": torch.arange(n) % 10,
    }, batch_size=[n])  # fmt: skip
    cfg = WAMConfig(num_blocks=1, width=8, num_heads=2, patch_size=1, history=2, chunk=1,
                    action_dim=2, latent_channels=2, latent_size=2, proprio_dim=3)  # fmt: skip
    seen = []
    real_loop = rel._train_loop

    def spy(loss_fn, params, data, **kw):
        def counted(batch):
            seen.append(batch["macro_step"].clone())
            return loss_fn(batch)

        return real_loop(counted, params, data, **kw)

    monkeypatch.setattr(rel, "_train_loop", spy)
    for weight in (1.0, 9.0):
        rel.fit_teacher(contexts, cfg, steps=30, batch_size=32, first_chunk_weight=weight,
                        progress=False)  # fmt: skip
        first = torch.cat(seen).eq(0).float().mean().item()
        # uniform: 1/10 first chunks; weight 9: 9 / (9 + 9) = 1/2
        assert abs(first - (0.1 if weight == 1.0 else 0.5)) < 0.08, (weight, first)
        seen.clear()
    with pytest.raises(KeyError, match="macro_step"):
        rel.fit_teacher(contexts.exclude("macro_step"), cfg, steps=1, first_chunk_weight=2.0,
                        progress=False)  # fmt: skip


_WITH_PLAN_DIAGNOSTICS = sorted(
    p.name
    for p in RELEASED_ROOT.glob("*")
    if (p / "card.json").exists()
    and "plan_diagnostics" in json.loads((p / "card.json").read_text())
)


@pytest.mark.slow
@pytest.mark.parametrize("task", _WITH_PLAN_DIAGNOSTICS)
def test_packaged_release_reproduces_its_recorded_plan_diagnostics(task):
    """The student's closed-loop plan diagnostics on the screening seeds match the card."""
    from torchrl_wamopd.evaluation import plan_quality

    rel = Release.load(task)
    rc = ReleaseConfig.from_dict(rel.card["release_config"])
    assert rel.horizon == rc.screening.max_macro_steps  # env_fn()'s episode length
    for t in rel.tasks:  # (a multi-task card records each task's own numbers)
        card = rel.card["per_task"][t] if len(rel.tasks) > 1 else rel.card
        recorded = card["plan_diagnostics"]["student"]
        got = plan_quality(rel.student, rel.codec, rel.env_fn(task=t),
                           seeds=rc.screening.screening_seeds, banks=rc.screening.screening_banks,
                           max_macro_steps=rc.screening.max_macro_steps, task=t)  # fmt: skip
        # float kernels differ between CPUs, and closed loop amplifies it: same roll-out
        # lengths within a few steps, the same plan error within 10 %
        assert abs(got["contexts"] - recorded["contexts"]) <= max(3, recorded["contexts"] // 10), t
        assert got["ratio"] == pytest.approx(recorded["ratio"], rel=0.1), t
        assert got["copy_mse"] == pytest.approx(recorded["copy_mse"], rel=0.1), t
