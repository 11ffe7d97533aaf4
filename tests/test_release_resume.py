"""A release killed during teacher training continues to the weights of an uninterrupted run."""

import json

import pytest
import torch
from test_release_quickstart import TINY

from torchrl_wamopd.trainers.loop_checkpoint import LoopCheckpoint
from torchrl_wamopd.trainers.release import ReleaseConfig, release

CFG = {**TINY, "teacher_steps": 6, "noise_scales": (1.0,), "temperature_seeds": (900_100,)}


class Killed(BaseException):
    """Stands for a kill: not an Exception, so nothing on the way catches it."""


@pytest.mark.slow
def test_killed_teacher_training_resumes_bit_identical(tmp_path, monkeypatch):
    demos = tmp_path / "demos"
    cfg = ReleaseConfig(**CFG)
    whole = release(cfg, out_dir=tmp_path / "whole", demos_dir=demos, progress=False,
                    command="test", checkpoint_every=2)  # fmt: skip
    assert not (tmp_path / "whole" / "work" / "teacher_loop.pt").exists()  # removed when done

    saved = []
    original = LoopCheckpoint.maybe_save

    def save_then_die(self, step, *args, **kwargs):
        wrote = original(self, step, *args, **kwargs)
        if wrote:
            saved.append(step)
        if step == 5:  # one step past the checkpoint at 4: that step is lost
            raise Killed

    monkeypatch.setattr(LoopCheckpoint, "maybe_save", save_then_die)
    with pytest.raises(Killed):
        release(cfg, out_dir=tmp_path / "cut", demos_dir=demos, progress=False,
                command="test", checkpoint_every=2)  # fmt: skip
    monkeypatch.setattr(LoopCheckpoint, "maybe_save", original)
    assert saved == [2, 4]
    ckpt = tmp_path / "cut" / "work" / "teacher_loop.pt"
    assert torch.load(ckpt, weights_only=True)["step"] == 4
    assert not (tmp_path / "cut" / "teacher").exists()

    resumed = release(cfg, out_dir=tmp_path / "cut", demos_dir=demos, progress=False,
                      command="test", checkpoint_every=2)  # fmt: skip
    a = (tmp_path / "whole" / "teacher" / "model.safetensors").read_bytes()
    b = (tmp_path / "cut" / "teacher" / "model.safetensors").read_bytes()
    assert a == b, "the resumed teacher differs from the uninterrupted one"
    curves = [json.loads((tmp_path / d / "work" / "curves.json").read_text())["teacher"]
              for d in ("whole", "cut")]  # fmt: skip
    assert curves[0] == curves[1] and len(curves[0]) == 6
    assert resumed["screening"] == whole["screening"]
    assert not ckpt.exists()


def test_a_torn_loop_checkpoint_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "loop.pt"
    path.write_bytes(b"\x00torn")
    net = torch.nn.Linear(2, 1)
    opt = torch.optim.AdamW(net.parameters())
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0)
    with pytest.raises(ValueError, match="loop.pt"):
        LoopCheckpoint(path, every=1).restore(net, opt, sched, torch.Generator())
    with pytest.raises(ValueError, match="every"):
        LoopCheckpoint(path, every=0)


@pytest.mark.slow
def test_temperature_screening_reuses_outcomes_of_the_same_weights(tmp_path):
    """A model screened once (under any name) is not rolled out again with a cache."""
    from torchrl_wamopd.releases import Release
    from torchrl_wamopd.trainers.release_rule import screen_temperatures

    rel = Release.load("PushCube-v1")
    env_fn = rel.env_fn(max_macro_steps=2)
    kw = dict(seeds=[900_100], banks=[0], task="PushCube-v1", scales=(1.0, 0.0),
              max_macro_steps=2, cache_dir=tmp_path / "cache", progress=False)  # fmt: skip
    first = screen_temperatures({"student_25": rel.student}, env_fn,
                                out_path=tmp_path / "a.json", **kw)  # fmt: skip
    again = screen_temperatures({"student": rel.student}, env_fn,
                                out_path=tmp_path / "b.json", **kw)  # fmt: skip
    assert again == {"student": first["student_25"]}
    assert (tmp_path / "a.json").exists() and not (tmp_path / "b.json").exists()
