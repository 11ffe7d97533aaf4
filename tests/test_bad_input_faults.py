"""Faults during OPD checkpointing: a run killed at any step resumes to the same adapters.

An iterative, aggregating OPD run (3 rounds) on real ManiSkill and a tiny real model is
killed (an exception injected with monkeypatch) at each write of its second
checkpoint; a fresh ``resume=True`` trainer must restart from the last complete
checkpoint, hold that checkpoint's adapters, and finish with exactly the adapters of
an uninterrupted run. Torn ``state.json`` / ``latest.json`` files are reported with
their name and fall back to the previous checkpoint.
"""

import copy
import os
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

# the kill helpers and points are those of the env-free checkpoint tests
from test_bad_input_checkpoints import POINTS, Killed, _kill_at, _same  # noqa: E402

from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.models._checkpoint import load_tensors
from torchrl_wamopd.modules import WorldActionModel, lora_state_dict
from torchrl_wamopd.trainers import OPDConfig, OPDTrainer
from torchrl_wamopd.transforms import make_wam_env
from torchrl_wamopd.utils import read_json

CFG = WAMConfig(
    num_blocks=1, width=32, num_heads=2, history=2, chunk=8, action_dim=8,
    latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4,
)  # fmt: skip
TASK = "PushCube-v1"
OPD = dict(
    task=TASK,
    mode="iterative",
    rounds=3,
    epochs=1,
    aggregate=True,
    num_trajectories=2,
    contexts=4,
    batch_size=2,
    lr=1e-3,
    screening_seeds=(),
    calibration_trajectories=1,
    grad_interaction_every=0,
)


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    codec = FrameAutoencoder(hidden=8).freeze()
    teacher = WorldActionModel(CFG, sampler="euler", video_steps=2, action_steps=2)
    student = WorldActionModel(copy.deepcopy(teacher.network), sampler="consistency")
    cfg = OPDConfig(**OPD)

    def env_fn():  # a fresh env per collection, as in production
        return make_wam_env(
            TASK, codec=codec, config=CFG, max_macro_steps=cfg.macro_steps_per_trajectory
        )

    return dict(teacher=teacher, student=student, cfg=cfg, env_fn=env_fn)


def _trainer(setup, out: Path, *, resume=False) -> OPDTrainer:
    return OPDTrainer(
        copy.deepcopy(setup["student"]),
        setup["teacher"],
        setup["env_fn"],
        config=setup["cfg"],
        out_dir=out,
        progress=False,
        resume=resume,
        screen=False,
    )


@pytest.fixture(scope="module")
def reference(setup, tmp_path_factory):
    """The uninterrupted run: final adapters and every checkpoint's adapters."""
    out = tmp_path_factory.mktemp("reference")
    trainer = _trainer(setup, out)
    trainer.train()
    per_iter = {
        i: load_tensors(out / "checkpoints" / f"iter_{i:03d}" / "adapters.safetensors")
        for i in (1, 2, 3)
    }
    return dict(final=lora_state_dict(trainer.student), per_iter=per_iter, out=out,
                history=trainer.history, buffer=len(trainer.replay_buffer))  # fmt: skip


# A fresh ManiSkill env per collection costs seconds: about a minute per case on a busy
# 2-core CPU. tests/test_bad_input_checkpoints.py runs the same kills without an env, fast.
pytestmark = pytest.mark.slow


#: on the real simulator, the three points where a crash used to lose or mix data (the
#: buffer write, the folder rename, the pointer); every point runs without an env in
#: tests/test_bad_input_checkpoints.py
REAL_ENV_POINTS = ("buffer", "rename", "pointer")


@pytest.mark.parametrize("point", REAL_ENV_POINTS)
def test_kill_at_each_checkpoint_step_resumes_to_identical_adapters(
    point, setup, reference, tmp_path, monkeypatch
):
    (target, attr, match), restart = POINTS[point]
    out = tmp_path / "run"
    _kill_at(monkeypatch, target, attr, match)
    with pytest.raises(Killed):
        _trainer(setup, out).train()
    monkeypatch.undo()
    # nothing half-written is visible: only complete checkpoint folders and the pointer
    names = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert all(n.startswith("iter_") or n == "latest.json" for n in names), names
    resumed = _trainer(setup, out, resume=True)
    assert resumed.iteration == restart
    assert _same(lora_state_dict(resumed.student), reference["per_iter"][restart])
    assert len(resumed.replay_buffer) == restart * OPD["contexts"]
    resumed.train()
    assert _same(lora_state_dict(resumed.student), reference["final"])
    assert len(resumed.replay_buffer) == reference["buffer"]
    # the selection and the history are those of the uninterrupted run
    sel = read_json(out / "selected" / "selection.json")
    strip = [{k: v for k, v in h.items() if k != "wall_s"} for h in sel["history"]]
    assert strip == [{k: v for k, v in h.items() if k != "wall_s"} for h in reference["history"]]
    assert _same(load_tensors(out / "selected" / "adapters.safetensors"),
                 load_tensors(reference["out"] / "selected" / "adapters.safetensors"))  # fmt: skip


def _run_two_rounds(setup, out):
    trainer = _trainer(setup, out)
    trainer.train(max_iterations=2)
    return trainer


def test_checkpoint_layout_has_no_shared_buffer(setup, reference):
    out = reference["out"]
    assert not (out / "buffer").exists()
    pointer = read_json(out / "checkpoints" / "latest.json")
    assert pointer == {"iteration": 3, "path": "iter_003"}
    for i in (1, 2, 3):
        d = out / "checkpoints" / f"iter_{i:03d}"
        assert TensorDict.load_memmap(d / "buffer").shape[0] == OPD["contexts"]
        assert read_json(d / "state.json")["config"] == setup["cfg"].to_dict()
    assert not [p for p in (out / "checkpoints").iterdir() if p.name.startswith(".")]
    assert os.path.isfile(out / "checkpoints" / "iter_001" / "calibration" / "meta.json")
