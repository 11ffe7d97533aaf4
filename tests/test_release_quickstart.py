"""End to end at reduced size on real ManiSkill: release -> quickstart report; packaged releases."""

import json
from dataclasses import asdict

import pytest

from torchrl_wamopd.cli import main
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
    max_macro_steps=2,
)


@pytest.mark.slow
def test_release_then_quickstart_writes_a_complete_report(tmp_path):
    cfg = ReleaseConfig(**TINY)
    card = release(cfg, out_dir=tmp_path / "rel", progress=False, command="test")
    for f in ("card.json", "card.md", "codec", "teacher", "student"):
        assert (tmp_path / "rel" / f).exists(), f
    assert card["data"]["demos"] == 2 and card["screening"]["units"] == 1
    student, teacher, codec, loaded = load_released(path=tmp_path / "rel")
    assert loaded == json.loads((tmp_path / "rel" / "card.json").read_text())
    assert student.sampler == "consistency" and teacher.sampler == "euler"
    assert teacher.config.history_actions is False  # the release recipe masks past chunks
    for who in ("teacher", "student"):
        rel = card["input_reliance"][who]
        assert set(rel) == {"none", "shuffle_frames", "zero_past_actions", "shuffle_proprio",
                            "zero_plan"}  # fmt: skip
        # past actions are masked out, so zeroing them changes nothing
        assert rel["zero_past_actions"] == pytest.approx(rel["none"], abs=1e-5)
    assert "Input reliance" in (tmp_path / "rel" / "card.md").read_text()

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
    assert card2["release_config"]["student_steps"] == 3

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
    student, teacher, codec, card = load_released(task)
    assert card["task"] == task
    assert asdict(teacher.config) == card["model_config"] == asdict(student.config)
    assert asdict(codec.config) == card["codec_config"]
    rc = ReleaseConfig.from_dict(card["release_config"])
    assert rc.task == task
    assert rc.history_actions == teacher.config.history_actions
    s = card["screening"]
    assert s["units"] == len(s["seeds"]) * len(s["banks"])
    assert 0.0 <= s["student_success"] <= 1.0 and 0.0 <= s["teacher_success"] <= 1.0


def test_cli_help_for_every_subcommand(capsys):
    for cmd in ("demos", "train-codec", "train-teacher", "distill-student", "release", "opd",
                "eval", "quickstart", "ppo", "ppo-student"):  # fmt: skip
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        assert e.value.code == 0
        assert "usage" in capsys.readouterr().out


def test_missing_release_names_the_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="card.json"):
        load_released(path=tmp_path / "nothing")
