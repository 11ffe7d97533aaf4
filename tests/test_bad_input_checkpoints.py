"""OPD checkpoints under faults, fast: the trainer's iterations driven without an env.

Each "iteration" writes seeded synthetic contexts into the trainer's replay buffer (the
TeacherLabeler labels them on write, as in a run), takes two optimiser steps and ends
with the trainer's own checkpoint and selection code. A kill (an exception injected
with monkeypatch) at each write of the second checkpoint must leave a run that resumes
from the last complete checkpoint and ends with bit-identical adapters, buffer and
selection. ``tests/test_bad_input_faults.py`` repeats this on real ManiSkill (slow).
"""

import copy
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

import torchrl_wamopd.trainers.opd_checkpoint as ckpt_module
import torchrl_wamopd.trainers.opd_screening as screening_module
import torchrl_wamopd.utils.io as io_module
from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.models._checkpoint import load_tensors
from torchrl_wamopd.modules import WorldActionModel, lora_state_dict
from torchrl_wamopd.trainers import OPDConfig, OPDTrainer
from torchrl_wamopd.utils import read_json

CFG = WAMConfig(
    num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
    latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3,
)  # fmt: skip
N = 4  # contexts per round
OPD = OPDConfig(
    task="PushCube-v1",
    mode="iterative",
    rounds=3,
    epochs=1,
    num_trajectories=2,
    contexts=N,
    batch_size=2,
    lr=1e-2,
    screening_seeds=(),
    calibration_trajectories=0,
    grad_interaction_every=0,
)


class Killed(Exception):
    """Stands for SIGKILL at a checkpoint step."""


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    teacher = WorldActionModel(CFG, sampler="euler", video_steps=2, action_steps=2)
    student = WorldActionModel(copy.deepcopy(teacher.network), sampler="consistency")
    return teacher, student


def _never():
    raise AssertionError("these tests collect no roll-outs")


def _trainer(models, out, *, resume=False, config=OPD):
    teacher, student = models
    return OPDTrainer(
        copy.deepcopy(student),
        teacher,
        _never,
        config=config,
        out_dir=out,
        progress=False,
        resume=resume,
        screen=False,
    )


def _contexts(round_index: int) -> TensorDict:
    g = torch.Generator().manual_seed(1000 + round_index)
    return TensorDict(
        {
            ("history", "latents"): torch.randn(N, 2, 2, 4, 4, generator=g),
            ("history", "actions"): torch.randn(N, 2, 2, 3, generator=g),
            ("history", "mask"): torch.ones(N, 2, dtype=torch.bool),
            "proprio": torch.randn(N, 4, generator=g),
            "task_cond": torch.randn(N, 3, generator=g),
            ("noise", "video"): torch.randn(N, 1, 2, 4, 4, generator=g),
            ("noise", "action"): torch.randn(N, 2, 3, generator=g),
            ("noise", "flow"): torch.randn(N, 2, 3, generator=g),
            "scene_seed": torch.arange(N) + 10 * round_index,
            "macro_step": torch.zeros(N, 1, dtype=torch.long),
            "success": torch.zeros(N, dtype=torch.bool),
            "teacher_executed": torch.zeros(N, dtype=torch.bool),
        },
        [N],
    )


def _iterate(trainer: OPDTrainer) -> None:
    """One round as the trainer's hooks run it, minus the roll-out."""
    batch = _contexts(trainer.iteration)
    batch.set_non_tensor("fresh", True)
    trainer.write_batch(batch)  # labels on write
    trainer.start_epoch(batch)
    while True:
        try:
            sub = trainer.next_minibatch(batch)
        except StopIteration:
            break
        trainer.stepper.step(trainer, sub)
    trainer.end_iteration()  # checkpoint + selection


def _run(trainer: OPDTrainer, until: int = 3) -> OPDTrainer:
    while trainer.iteration < until:
        _iterate(trainer)
    return trainer


@pytest.fixture(scope="module")
def reference(models, tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    trainer = _run(_trainer(models, out))
    return dict(
        out=out,
        final=lora_state_dict(trainer.student),
        per_iter={
            i: load_tensors(out / "checkpoints" / f"iter_{i:03d}" / "adapters.safetensors")
            for i in (1, 2, 3)
        },
        buffer=trainer.replay_buffer.storage[: len(trainer.replay_buffer)].clone(),
        history=trainer.history,
        optim=copy.deepcopy(trainer.optimizer.state_dict()),
    )


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _kill_at(monkeypatch, target, attr, match, nth=2):
    """Raise :class:`Killed` at the ``nth`` call of ``target.attr`` whose path ``match``es."""
    real = getattr(target, attr)
    seen = []

    def wrapper(*args, **kwargs):
        paths = [Path(a) for a in (*args, *kwargs.values()) if isinstance(a, (str, Path))]
        if any(match(p) for p in paths):
            seen.append(1)
            if len(seen) == nth:
                raise Killed(f"killed at {attr} {paths}")
        return real(*args, **kwargs)

    monkeypatch.setattr(target, attr, wrapper)


#: checkpoint step -> (where the kill is injected, the iteration a resume restarts from)
POINTS = {
    "adapters": ((ckpt_module, "save_lora_adapters", lambda p: p.name == "adapters.safetensors"), 1),
    # (serialised in memory by torch.save, then written by atomic_write_bytes)
    "optimizer": ((ckpt_module, "atomic_write_bytes", lambda p: p.name == "optimizer.pt"), 1),
    "rng": ((ckpt_module, "atomic_write_bytes", lambda p: p.name == "rng.pt"), 1),
    "buffer": ((TensorDict, "memmap", lambda p: p.name == "buffer"), 1),
    "state": ((ckpt_module, "atomic_write_json", lambda p: p.name == "state.json"), 1),
    "rename": ((io_module.os, "replace", lambda p: p.name.startswith("iter_")), 1),
    # the pointer names the checkpoint to resume: a complete iter_002 it does not name yet
    # is redone (and replaced) exactly
    "pointer": ((ckpt_module, "atomic_write_json", lambda p: p.name == "latest.json"), 1),
    "selected_adapters": ((screening_module.os, "replace", lambda p: p.parent.name == "selected"
                           and p.name == "adapters.safetensors"), 2),
    "selection": ((screening_module, "atomic_write_json", lambda p: p.name == "selection.json"), 2),
}  # fmt: skip


def _check_finish(resumed, reference, out):
    _run(resumed)
    assert _same(lora_state_dict(resumed.student), reference["final"])
    buf = resumed.replay_buffer.storage[: len(resumed.replay_buffer)]
    assert buf.shape == reference["buffer"].shape
    for key in reference["buffer"].keys(True, True):
        assert torch.equal(buf[key], reference["buffer"][key]), key
    strip = [{k: v for k, v in h.items() if k != "wall_s"} for h in resumed.history]
    assert strip == [{k: v for k, v in h.items() if k != "wall_s"} for h in reference["history"]]
    sel = read_json(out / "selected" / "selection.json")
    assert (
        sel["selected"]["iteration"]
        == read_json(reference["out"] / "selected" / "selection.json")["selected"]["iteration"]
    )
    assert _same(load_tensors(out / "selected" / "adapters.safetensors"),
                 load_tensors(reference["out"] / "selected" / "adapters.safetensors"))  # fmt: skip


@pytest.mark.parametrize("point", list(POINTS))
def test_kill_at_each_checkpoint_step_resumes_to_identical_adapters(
    point, models, reference, tmp_path, monkeypatch
):
    (target, attr, match), restart = POINTS[point]
    out = tmp_path / "run"
    _kill_at(monkeypatch, target, attr, match)
    with pytest.raises(Killed):
        _run(_trainer(models, out))
    monkeypatch.undo()
    names = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert all(n.startswith("iter_") or n == "latest.json" for n in names), names
    resumed = _trainer(models, out, resume=True)
    assert resumed.iteration == restart
    assert _same(lora_state_dict(resumed.student), reference["per_iter"][restart])
    assert len(resumed.replay_buffer) == restart * N
    _check_finish(resumed, reference, out)


def test_resume_after_a_kill_and_then_a_second_kill(models, reference, tmp_path, monkeypatch):
    out = tmp_path / "run"
    _kill_at(monkeypatch, ckpt_module, "atomic_write_json", lambda p: p.name == "state.json")
    with pytest.raises(Killed):
        _run(_trainer(models, out))
    monkeypatch.undo()
    # the redo of iteration 2 dies too, this time between the rename and the pointer
    _kill_at(monkeypatch, ckpt_module, "atomic_write_json", lambda p: p.name == "latest.json", 1)
    with pytest.raises(Killed):
        _run(_trainer(models, out, resume=True))
    monkeypatch.undo()
    resumed = _trainer(models, out, resume=True)
    assert resumed.iteration == 1
    _check_finish(resumed, reference, out)


def test_more_rounds_extend_a_finished_run_as_a_longer_run_would_go(models, reference, tmp_path):
    out = tmp_path / "run"
    short = OPDConfig(**{**OPD.flat_dict(), "rounds": 2})
    _run(_trainer(models, out, config=short), until=2)
    resumed = _trainer(models, out, resume=True, config=short)  # nothing left to do
    assert resumed.iteration == 2 and resumed.stop_after == 2
    extended = _trainer(models, out, resume=True, config=OPD)  # rounds 2 -> 3
    assert extended.iteration == 2 and extended.stop_after == 3
    assert read_json(out / "extensions.json")[0]["from_rounds"] == 2
    assert OPDConfig.load(out / "config.json") == OPD
    _check_finish(extended, reference, out)


@pytest.mark.parametrize(
    "change", [{"rounds": 2}, {"rounds": 4, "lr": 1e-3}, {"rounds": 4, "beta_schedule": "linear"}]
)
def test_resume_refuses_fewer_rounds_or_any_other_change(change, models, tmp_path):
    out = tmp_path / "run"
    _run(_trainer(models, out), until=1)
    other = OPDConfig(**{**OPD.flat_dict(), **change})
    with pytest.raises(ValueError, match="config differs from the stored one.*rounds"):
        _trainer(models, out, resume=True, config=other)
    assert not (out / "extensions.json").exists()
    assert OPDConfig.load(out / "config.json") == OPD


def test_resume_may_change_the_collector_backend_and_records_it(tmp_path):
    """How contexts are collected is not what is computed: the backend may change on resume."""
    from torchrl_wamopd.trainers.opd_checkpoint import store_config

    out = tmp_path / "run"
    out.mkdir()
    store_config(out, OPD, resume=False)
    on_ray = OPDConfig(**{**OPD.flat_dict(), "collector_backend": "ray"})
    store_config(out, on_ray, resume=True)
    assert OPDConfig.load(out / "config.json") == on_ray
    store_config(out, on_ray, resume=True)  # no change: nothing recorded
    (change,) = read_json(out / "extensions.json")
    assert change["collector_backend"] == ["local", "ray"]
    lr = OPDConfig(**{**on_ray.flat_dict(), "collector_backend": "local", "lr": 1e-3})
    with pytest.raises(ValueError, match=r"config differs .*'lr'.*collector backend may change"):
        store_config(out, lr, resume=True)
    assert OPDConfig.load(out / "config.json") == on_ray  # nothing written


@pytest.mark.parametrize("torn", ["iter_002/state.json", "latest.json"])
def test_torn_json_is_named_and_falls_back(torn, models, reference, tmp_path):
    out = tmp_path / "run"
    _run(_trainer(models, out), until=2)
    path = out / "checkpoints" / torn
    path.write_text(path.read_text()[:25])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed = _trainer(models, out, resume=True)
    msgs = " ".join(str(w.message) for w in caught)
    assert str(path) in msgs and "torn" in msgs, msgs
    restart = 1 if torn.endswith("state.json") else 2
    assert resumed.iteration == restart
    assert _same(lora_state_dict(resumed.student), reference["per_iter"][restart])
    _check_finish(resumed, reference, out)


def test_a_deleted_buffer_falls_back_to_the_previous_checkpoint(models, reference, tmp_path):
    import shutil

    out = tmp_path / "run"
    _run(_trainer(models, out), until=2)
    shutil.rmtree(out / "checkpoints" / "iter_002" / "buffer")
    with pytest.warns(UserWarning, match="cannot read its buffer"):
        resumed = _trainer(models, out, resume=True)
    assert resumed.iteration == 1
    _check_finish(resumed, reference, out)


def test_fixed_package_and_non_aggregating_runs_store_what_they_need(models, tmp_path):
    fixed = OPDConfig(**{**OPD.flat_dict(), "mode": "fixed_package", "rounds": 1, "epochs": 3})
    trainer = _trainer(models, tmp_path / "fixed", config=fixed)
    _iterate(trainer)  # the package
    for _ in range(2):  # two more epochs over it: no new contexts
        trainer.end_iteration()
    ckpt = tmp_path / "fixed" / "checkpoints"
    assert [p.name for p in sorted(ckpt.glob("iter_*/buffer"))] == ["buffer"]
    assert read_json(ckpt / "iter_003" / "state.json")["buffer_parts"] == ["iter_001/buffer"]
    resumed = _trainer(models, tmp_path / "fixed", resume=True, config=fixed)
    assert resumed.iteration == 3 and len(resumed.replay_buffer) == N

    replace = OPDConfig(**{**OPD.flat_dict(), "aggregate": False})
    trainer = _run(_trainer(models, tmp_path / "replace", config=replace), until=2)
    state = read_json(tmp_path / "replace" / "checkpoints" / "iter_002" / "state.json")
    assert state["buffer_parts"] == ["iter_002/buffer"] and state["buffer_size"] == N
    resumed = _trainer(models, tmp_path / "replace", resume=True, config=replace)
    a = trainer.replay_buffer.storage[:N]
    b = resumed.replay_buffer.storage[: len(resumed.replay_buffer)]
    assert all(torch.equal(a[k], b[k]) for k in a.keys(True, True))


def test_checkpoints_of_another_config_are_never_resumed(models, tmp_path):
    out = tmp_path / "run"
    _run(_trainer(models, out), until=2)
    other = OPDConfig(**{**OPD.flat_dict(), "lr": 5e-3})
    # e.g. `wamopd opd --overwrite` with another lr, killed before its first checkpoint
    other.save(out / "config.json")
    with pytest.warns(UserWarning, match="written by another config"):
        resumed = _trainer(models, out, resume=True, config=other)
    assert resumed.iteration == 0 and len(resumed.replay_buffer) == 0


def test_resume_with_another_config_is_refused_before_writing(models, tmp_path):
    out = tmp_path / "run"
    _run(_trainer(models, out), until=1)
    before = (out / "config.json").read_bytes()
    other = OPDConfig(**{**OPD.flat_dict(), "lr": 5e-3})
    with pytest.raises(ValueError, match="config differs"):
        _trainer(models, out, resume=True, config=other)
    assert (out / "config.json").read_bytes() == before


def test_checkpoint_layout(reference):
    out = reference["out"]
    assert not (out / "buffer").exists()  # no shared folder rewritten in place
    assert read_json(out / "checkpoints" / "latest.json") == {"iteration": 3, "path": "iter_003"}
    for i in (1, 2, 3):
        d = out / "checkpoints" / f"iter_{i:03d}"
        # each checkpoint stores its round's contexts and lists the parts of its buffer
        assert TensorDict.load_memmap(d / "buffer").shape[0] == N
        state = read_json(d / "state.json")
        assert state["config"] == OPD.to_dict() and state["buffer_size"] == i * N
        assert state["buffer_parts"] == [f"iter_{j:03d}/buffer" for j in range(1, i + 1)]
    assert not [p for p in (out / "checkpoints").iterdir() if p.name.startswith(".")]


def test_checkpoints_of_the_old_layout_still_resume(models, reference, tmp_path):
    import json
    import shutil

    out = tmp_path / "run"
    trainer = _run(_trainer(models, out), until=2)
    # version 0.1.0: one shared buffer/ folder, no pointer, no parts / config in state.json
    trainer.replay_buffer.storage[: len(trainer.replay_buffer)].memmap(out / "buffer")
    ckpt = out / "checkpoints"
    (ckpt / "latest.json").unlink()
    for i in (1, 2):
        d = ckpt / f"iter_{i:03d}"
        shutil.rmtree(d / "buffer")
        state = read_json(d / "state.json")
        for key in ("buffer_parts", "buffer_size", "calibration", "config"):
            state.pop(key)
        (d / "state.json").write_text(json.dumps(state))
    resumed = _trainer(models, out, resume=True)
    assert resumed.iteration == 2 and len(resumed.replay_buffer) == 2 * N
    _check_finish(resumed, reference, out)


def test_saving_with_a_bad_config_leaves_the_old_checkpoint_whole(tmp_path):
    """A config that cannot be written is refused before the weights are replaced."""
    import torch

    from torchrl_wamopd.models import WAMConfig
    from torchrl_wamopd.models._checkpoint import save_checkpoint
    from torchrl_wamopd.modules import WorldActionModel

    cfg = WAMConfig(num_blocks=1, width=16, num_heads=2, history=1, chunk=2, action_dim=2,
                    latent_channels=2, latent_size=4, proprio_dim=3)  # fmt: skip
    model = WorldActionModel(cfg)
    model.save_pretrained(tmp_path / "m")
    before = {f.name: f.read_bytes() for f in (tmp_path / "m").iterdir()}
    other = WorldActionModel(cfg)
    with torch.no_grad():
        for p in other.parameters():
            p.add_(1.0)
    with pytest.raises(TypeError, match="not JSON data"):
        save_checkpoint(other, {"bad": object()}, tmp_path / "m", weights="model.safetensors",
                        config_name="config.json")  # fmt: skip
    assert {f.name: f.read_bytes() for f in (tmp_path / "m").iterdir()} == before
    WorldActionModel.from_pretrained(tmp_path / "m")  # still loads


def test_non_finite_weights_are_refused_on_load_naming_the_key(tmp_path):
    from safetensors.torch import load_file, save_file

    from torchrl_wamopd.models import WAMConfig
    from torchrl_wamopd.modules import WorldActionModel

    cfg = WAMConfig(num_blocks=1, width=16, num_heads=2, history=1, chunk=2, action_dim=2,
                    latent_channels=2, latent_size=4, proprio_dim=3)  # fmt: skip
    WorldActionModel(cfg).save_pretrained(tmp_path / "m")
    [weights] = [f for f in (tmp_path / "m").iterdir() if f.suffix == ".safetensors"]
    state = load_file(str(weights))
    key = next(k for k, v in state.items() if v.is_floating_point())
    state[key] = state[key].clone().fill_(float("nan"))
    save_file(state, str(weights))
    with pytest.raises(ValueError, match=rf"{weights.name}.*{key!r}.*non-finite"):
        WorldActionModel.from_pretrained(tmp_path / "m")


@pytest.mark.parametrize("name", ["optimizer.pt", "rng.pt"])
def test_a_torn_optimizer_or_rng_file_is_named_on_resume(name, models, reference, tmp_path):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(reference["out"], out)
    latest = sorted((out / "checkpoints").glob("iter_*"))[-1]
    (latest / name).write_bytes((latest / name).read_bytes()[:10])  # torn by a crash
    with pytest.raises(ValueError, match=rf"{latest.name}/{name}.*torn"):
        _trainer(models, out, resume=True)
