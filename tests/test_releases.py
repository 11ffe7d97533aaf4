"""Release: the packaged releases load as before, and env_fn() builds the env the closures built."""

import json
import pickle
import shutil
from pathlib import Path

import pytest
import torch

from torchrl_wamopd.releases import (
    RELEASED_ROOT,
    Release,
    load_released,
    release_horizon,
    released_dir,
)
from torchrl_wamopd.trainers.config_tree import flat_view
from torchrl_wamopd.transforms import make_wam_env

PACKAGED = sorted(p.name for p in RELEASED_ROOT.glob("*") if (p / "card.json").exists())


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(
        sa[k].dtype == sb[k].dtype and torch.equal(sa[k], sb[k]) for k in sa
    )


def test_the_packaged_releases():
    assert PACKAGED == ["DrawSVG-v1", "PullCube-v1", "PushCube-v1"]


@pytest.mark.parametrize("task", PACKAGED)
def test_packaged_release_is_the_tuple_load_released_gives(task):
    release = Release.load(task)
    student, teacher, codec, card = load_released(task)
    assert release.name == task and release.task == card["task"] == release.tasks[0]
    assert release.path == released_dir(task)
    assert release.card == card == json.loads((released_dir(task) / "card.json").read_text())
    for got, want in ((release.student, student), (release.teacher, teacher),
                      (release.codec, codec)):  # fmt: skip
        assert type(got) is type(want) and _same_weights(got, want)
        assert not got.training
        assert not any(p.requires_grad for p in got.parameters())
    assert release.student.sampler == "consistency" and release.teacher.sampler == "euler"
    assert release.student.config == release.teacher.config == student.config
    assert release.horizon == flat_view(card["release_config"])["max_macro_steps"]
    assert release.horizon == release_horizon(card)
    horizons = {
        "PushCube-v1": 20,
        "DrawSVG-v1": 62,
        "PullCube-v1": 20,
        "PushCube-v1+PullCube-v1": 20,
    }
    assert release.horizon == horizons[task]


# (each case builds two ManiSkill envs: one in the fast lane, the others slow)
@pytest.mark.parametrize(
    "task", [t if t == "PushCube-v1" else pytest.param(t, marks=pytest.mark.slow) for t in PACKAGED]
)
def test_env_fn_builds_the_env_of_load_released_and_the_closure(task):
    release = Release.load(task)
    student, _, codec, card = load_released(task)

    def closure():  # the make_wam_env closure that callers wrote before Release
        return make_wam_env(release.task, codec=codec, config=student.config,
                            max_macro_steps=release_horizon(card))  # fmt: skip

    new, old = release.env_fn()(), closure()
    try:
        assert new.observation_spec == old.observation_spec
        assert new.action_spec == old.action_spec
        assert new.full_done_spec == old.full_done_spec
        assert new.full_reward_spec == old.full_reward_spec
        assert new.base_env.max_episode_steps == old.base_env.max_episode_steps
        assert new.base_env.max_episode_steps == release.horizon * student.config.chunk
        a, b = new.reset(seed=900_000), old.reset(seed=900_000)
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in (("history", "latents"), "latent", "proprio", "macro_step"):
            assert torch.equal(a[key], b[key]), key
    finally:
        new.close()
        old.close()


def test_env_fn_overrides_reach_make_wam_env():
    release = Release.load("PushCube-v1")
    make = release.env_fn(max_macro_steps=3, seed=11, task="PullCube-v1")
    assert make.args == ("PullCube-v1",)
    assert make.keywords["max_macro_steps"] == 3 and make.keywords["seed"] == 11
    assert make.keywords["codec"] is release.codec
    assert make.keywords["config"] is release.student.config
    assert release.env_fn().keywords["max_macro_steps"] == release.horizon
    assert release.env_fn().args == ("PushCube-v1",)
    # a partial of module-level functions and modules: it ships to worker processes
    clone = pickle.loads(pickle.dumps(release.env_fn()))
    assert clone.args == ("PushCube-v1",) and _same_weights(clone.keywords["codec"], release.codec)


def test_load_takes_a_folder_and_path_wins(tmp_path, monkeypatch):
    folder = tmp_path / "my_release"  # the packaged pair, carded as another task
    shutil.copytree(released_dir("PushCube-v1"), folder)
    card = json.loads((folder / "card.json").read_text())
    (folder / "card.json").write_text(json.dumps({**card, "task": "PullCube-v1"}))
    packaged = Release.load("PushCube-v1")
    for got in (Release.load(folder), Release.load(str(folder)),
                Release.load("PushCube-v1", path=folder)):  # fmt: skip
        assert got.path == folder and got.task == "PullCube-v1"
        assert _same_weights(got.student, packaged.student)
    monkeypatch.chdir(tmp_path)  # a bare folder name that is no packaged task
    assert Release.load("my_release").path == Path("my_release")
    with pytest.raises(FileNotFoundError, match=r"no_such.*missing card\.json.*PushCube-v1"):
        Release.load(tmp_path / "no_such")
    with pytest.raises(FileNotFoundError, match="missing card.json"):
        Release.load("NoSuchTask-v1")
    with pytest.raises(ValueError, match="give a task or a path"):
        Release.load()
    with pytest.raises(ValueError, match="give a task or a path"):
        load_released()


def test_load_refuses_a_card_that_does_not_match_the_weights(tmp_path):
    folder = tmp_path / "rel"
    shutil.copytree(released_dir("PushCube-v1"), folder)
    card = json.loads((folder / "card.json").read_text())
    bad = {**card, "model_config": {**card["model_config"], "width": 7}}
    (folder / "card.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="model_config does not match"):
        Release.load(folder)
    bad = {**card, "codec_config": {**card["codec_config"], "hidden": 3}}
    (folder / "card.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="codec_config does not match"):
        Release.load(folder)
    (folder / "card.json").write_text(json.dumps({k: v for k, v in card.items() if k != "task"}))
    with pytest.raises(ValueError, match="no 'task' entry"):
        Release.load(folder)


def test_release_built_from_models_needs_a_task_that_agrees_with_its_card():
    r = Release.load("PushCube-v1")
    bare = Release(student=r.student, teacher=r.teacher, codec=r.codec, task="PushCube-v1")
    assert bare.card == {} and bare.horizon == 20 and bare.path is None
    assert bare.env_fn().keywords == r.env_fn().keywords
    assert "PushCube-v1" in repr(bare) and "Sequential" not in repr(bare)  # no model dumps
    with pytest.raises(ValueError, match="needs a task"):
        Release(student=r.student, teacher=r.teacher, codec=r.codec)
    with pytest.raises(ValueError, match="card is for 'PushCube-v1'"):
        Release(student=r.student, teacher=r.teacher, codec=r.codec, card=r.card,
                task="PullCube-v1")  # fmt: skip


@pytest.mark.parametrize("task", PACKAGED)
def test_every_packaged_pair_passes_the_release_rule(task):
    """Second generation only: the teacher passed the gate, and the card records both
    deployment temperatures and the generation's one student budget."""
    from torchrl_wamopd.trainers.release_rule import NOISE_SCALES, STUDENT_BUDGETS, teacher_gate

    release = Release.load(task)
    card = release.card
    gate = card["teacher_gate"]
    assert gate["passed"]
    # each task's recorded gate is what the card's own screening numbers for it give
    for t in release.tasks:
        numbers = card["per_task"][t] if len(release.tasks) > 1 else card
        again = teacher_gate(numbers["screening"]["teacher_success"],
                             numbers["plan_diagnostics"]["teacher"])  # fmt: skip
        assert again["passed"] and again["checks"]["plan_reliance"]["value"] >= 2.0
        assert again == (gate["per_task"][t] if len(release.tasks) > 1 else gate)
    dep = card["deployment"]
    assert dep["scales"] == list(NOISE_SCALES) and dep["units"] >= 20
    assert not set(dep["seeds"]) & set(card["screening"]["seeds"])  # units of their own
    for role in ("teacher", "student"):
        by_scale = {float(k): v for k, v in dep["successes"][role].items()}
        assert dep[f"{role}_noise_scale"] == max(by_scale, key=lambda s: (by_scale[s], s))
    steps = {
        t: flat_view(Release.load(t).card["release_config"])["student_steps"] for t in PACKAGED
    }
    assert steps[task] in STUDENT_BUDGETS and set(steps.values()) == {steps[task]}
