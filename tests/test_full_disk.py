"""A real full disk: the project's writers on a small tmpfs made for each test.

``tests/test_bad_input_loading.py`` simulates a full disk by making a write raise
``OSError(ENOSPC)``; here the disk is full for real. Each test mounts a tmpfs of
:data:`DISK_KIB` KiB, writes the previous version of a file, then fills the disk with
a filler file until the new version does not fit (part of it does: the write is torn
by the kernel, not by a patch) and saves again. Every writer must raise ``OSError``
(``errno.ENOSPC``) naming the file it was writing, leave the previous version
byte-identical and loadable bit-identically, and leave no temporary file (nor the
disk space of one) behind; once the disk has room the same save succeeds.

Mounting needs root (or ``CAP_SYS_ADMIN``); elsewhere the tests are skipped, saying so.
"""

import errno
import math
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from torchrl_wamopd.evaluation.cache import OutcomeCache
from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.models import CodecConfig, FrameAutoencoder, WAMConfig, WorldActionTransformer
from torchrl_wamopd.modules import WorldActionModel
from torchrl_wamopd.modules.lora import (
    apply_joint_lora,
    load_lora_adapters,
    lora_state_dict,
    save_lora_adapters,
)
from torchrl_wamopd.trainers.loop_checkpoint import LoopCheckpoint
from torchrl_wamopd.utils.io import atomic_write_json, atomic_write_text, read_json

DISK_KIB = 2048
CFG = WAMConfig(num_blocks=1, width=16, num_heads=2, history=1, chunk=2, action_dim=2,
                latent_channels=2, latent_size=4, proprio_dim=3)  # fmt: skip
CODEC = CodecConfig(image_size=16, latent_channels=2, latent_size=4, hidden=4)


class SmallDisk:
    """A mounted tmpfs of a few blocks, and a filler file that takes the free space."""

    def __init__(self, root: Path):
        self.root = root
        self.filler = root / "filler.bin"

    @property
    def block(self) -> int:
        """The filesystem's block size (what files are allocated in)."""
        return os.statvfs(self.root).f_frsize

    def free(self) -> int:
        """Free bytes."""
        st = os.statvfs(self.root)
        return st.f_bavail * st.f_frsize

    def blocks(self, nbytes: int) -> int:
        """Bytes that ``nbytes`` of file data take on the disk (whole blocks)."""
        return math.ceil(nbytes / self.block) * self.block

    def short_of(self, nbytes: int) -> int:
        """Free space one block short of a file of ``nbytes``: all of it but its last block fits."""
        return self.blocks(nbytes) - self.block

    def fill(self, leave: int) -> None:
        """Grow the filler until at most ``leave`` bytes (rounded up to a block) are free."""
        want = self.free() - self.blocks(leave)
        assert want >= 0, f"the disk has {self.free()} bytes free, fewer than {leave}"
        with open(self.filler, "ab") as f:
            f.write(b"\0" * want)
        assert self.free() == self.blocks(leave), (self.free(), leave)

    def empty(self) -> None:
        """Remove the filler: the disk has room again."""
        self.filler.unlink(missing_ok=True)


@pytest.fixture
def disk(tmp_path):
    """A real, small filesystem (tmpfs of ``DISK_KIB`` KiB), unmounted on teardown."""
    root = tmp_path / "disk"
    root.mkdir()
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("full-disk tests: no mount / umount binary on this machine")
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={DISK_KIB}k,mode=0700", "tmpfs",
                           str(root)], capture_output=True, text=True)  # fmt: skip
    if proc.returncode != 0:
        pytest.skip(f"full-disk tests need to mount a tmpfs (root or CAP_SYS_ADMIN): "
                    f"mount exited {proc.returncode}: {proc.stderr.strip()}")  # fmt: skip
    try:
        assert os.path.ismount(root), f"mount succeeded but {root} is not a mount point"
        yield SmallDisk(root)
    finally:
        done = subprocess.run(["umount", str(root)], capture_output=True, text=True)
        if done.returncode != 0:  # something still holds it open: detach it anyway
            subprocess.run(["umount", "-l", str(root)], capture_output=True, text=True)
        assert not os.path.ismount(root), f"could not unmount the test tmpfs at {root}"


def _files(d: Path) -> dict[str, bytes]:
    """Every entry of ``d`` (hidden ones too) with its bytes."""
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _assert_full_disk_error(info, target: Path) -> None:
    """A typed error that names the file being written and says the disk is full."""
    err = info.value
    assert isinstance(err, OSError) and err.errno == errno.ENOSPC, repr(err)
    assert err.filename == str(target), (err.filename, str(target))
    msg = str(err)
    assert "No space left on device" in msg and target.name in msg and str(target) in msg, msg
    assert "previous version is kept" in msg, msg


def _perturbed(module: torch.nn.Module) -> torch.nn.Module:
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.5)
    return module


# -------------------------------------------------------------------- checkpoints
def _model():
    torch.manual_seed(0)
    return WorldActionModel(CFG)


def _codec():
    torch.manual_seed(0)
    return FrameAutoencoder(CODEC)


MODELS = {
    "model": (_model, WorldActionModel, "model.safetensors", "config.json"),
    "codec": (_codec, FrameAutoencoder, "codec.safetensors", "codec_config.json"),
}


@pytest.mark.parametrize("name", list(MODELS))
@pytest.mark.parametrize("short", ["weights", "config"])
def test_a_model_checkpoint_that_does_not_fit_keeps_the_previous_one(disk, name, short):
    """``save_pretrained`` over a checkpoint: the weights (or, once they fit, the config) fail."""
    build, cls, weights, config = MODELS[name]
    d = disk.root / "ckpt"
    original = build()
    original.save_pretrained(d)
    before, state = _files(d), {k: v.clone() for k, v in original.state_dict().items()}
    newer = _perturbed(build())
    # weights: all but a block of the new weights fit; config: they fit, their config does not
    size = len(before[weights])
    disk.fill(disk.short_of(size) if short == "weights" else disk.blocks(size))
    free = disk.free()
    with pytest.raises(OSError) as info:
        newer.save_pretrained(d)
    _assert_full_disk_error(info, d / (weights if short == "weights" else config))
    assert _files(d) == before, "the previous checkpoint changed or a temporary file was left"
    assert disk.free() == free, "a temporary file still holds disk space"
    assert _same(cls.from_pretrained(d).state_dict(), state)  # bit-identical
    disk.empty()
    newer.save_pretrained(d)  # with room again, the same save goes through
    assert _same(cls.from_pretrained(d).state_dict(), newer.state_dict())


def _adapted(seed: int):
    torch.manual_seed(0)
    model = apply_joint_lora(WorldActionTransformer(CFG), rank=8)
    torch.manual_seed(seed)
    with torch.no_grad():
        for v in lora_state_dict(model).values():
            v.normal_()
    return model


def test_an_adapter_file_that_does_not_fit_keeps_the_previous_one(disk):
    path = disk.root / "run" / "adapters.safetensors"
    first = _adapted(1)
    save_lora_adapters(first, path)
    before, want = _files(path.parent), {k: v.clone() for k, v in lora_state_dict(first).items()}
    disk.fill(disk.short_of(path.stat().st_size))
    free = disk.free()
    with pytest.raises(OSError) as info:
        save_lora_adapters(_adapted(2), path)
    _assert_full_disk_error(info, path)
    assert _files(path.parent) == before
    assert disk.free() == free
    fresh = load_lora_adapters(_adapted(3), path)
    assert _same(lora_state_dict(fresh), want)  # the first adapters, bit-identical


def _loop_objects(seed: int = 0):
    torch.manual_seed(seed)
    net = WorldActionTransformer(CFG)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0)
    return net, opt, sched, torch.Generator().manual_seed(seed)


def _train_step(net, opt, sched):
    opt.zero_grad()
    sum(p.square().sum() for p in net.parameters()).backward()
    opt.step()
    sched.step()


def test_a_loop_checkpoint_that_does_not_fit_keeps_the_previous_one(disk):
    path = disk.root / "work" / "loop.pt"
    net, opt, sched, gen = _loop_objects()
    ckpt = LoopCheckpoint(path, every=1, key="run")
    _train_step(net, opt, sched)
    assert ckpt.maybe_save(1, net, opt, sched, gen, losses=[0.5])
    before = _files(path.parent)
    saved = {k: v.clone() for k, v in net.state_dict().items()}
    _train_step(net, opt, sched)
    disk.fill(disk.short_of(path.stat().st_size))
    free = disk.free()
    with pytest.raises(OSError) as info:
        ckpt.maybe_save(2, net, opt, sched, gen, losses=[0.5, 0.4])
    _assert_full_disk_error(info, path)
    assert _files(path.parent) == before
    assert disk.free() == free
    fresh, fopt, fsched, fgen = _loop_objects(seed=7)
    step, losses = LoopCheckpoint(path, every=1, key="run").restore(fresh, fopt, fsched, fgen)
    assert (step, losses) == (1, [0.5])
    assert _same(fresh.state_dict(), saved)  # the step-1 weights, bit-identical
    disk.empty()
    assert ckpt.maybe_save(2, net, opt, sched, gen, losses=[0.5, 0.4])
    assert LoopCheckpoint(path, every=1, key="run").restore(fresh, fopt, fsched, fgen)[0] == 2


# ------------------------------------------------------------------------ records
def _record(units: int) -> PairedResult:
    return PairedResult(
        {"reference": "released", "policies": ["released", "adapted"]},
        [{"task": "PushCube-v1", "seed": s, "bank": 0,
          "outcomes": {"released": {"success": s % 2 == 0}, "adapted": {"success": s % 3 == 0}}}
         for s in range(units)],
    )  # fmt: skip


def _writers():
    """``name -> (write(path, big), read(path))``: a small record first, then a big one."""

    def cache_write(path, big):
        n = 2000 if big else 1
        OutcomeCache(path.parent.parent).put(path.parent.name, path.stem,
                                             {f"unit-{i}": {"success": True} for i in range(n)})  # fmt: skip

    return {
        "atomic_write_json": (
            lambda p, big: atomic_write_json(p, {"values": list(range(5000 if big else 3))}),
            read_json,
        ),
        "atomic_write_text": (
            lambda p, big: atomic_write_text(p, "| row |\n" * (5000 if big else 1)),
            lambda p: p.read_text(),
        ),
        "evaluation record (per unit)": (
            lambda p, big: _record(300 if big else 1).to_json(p, summary=False),
            lambda p: PairedResult.from_json(p).units,
        ),
        "evaluation record (final)": (
            lambda p, big: _record(300 if big else 1).to_json(p),
            lambda p: PairedResult.from_json(p).units,
        ),
        "outcome cache": (cache_write, read_json),
    }


WRITERS = _writers()


@pytest.mark.parametrize("name", list(WRITERS))
def test_a_record_that_does_not_fit_keeps_the_previous_one(disk, name):
    write, read = WRITERS[name]
    path = disk.root / "PushCube-v1" / "abc123.json"
    write(path, False)
    before, content = _files(path.parent), read(path)
    disk.fill(disk.block)  # one block free: the new record's first block is written
    free = disk.free()
    with pytest.raises(OSError) as info:
        write(path, True)
    _assert_full_disk_error(info, path)
    assert _files(path.parent) == before, "the previous record changed or a temporary file was left"
    assert disk.free() == free
    assert read(path) == content
    disk.empty()
    write(path, True)
    assert read(path) != content and path.stat().st_size > 2 * disk.block  # it was torn


def test_a_paired_evaluation_on_a_full_disk_stops_naming_its_record_and_resumes(disk):
    """The record written after every unit: the disk fills up during the second unit."""
    from tensordict.nn import TensorDictModule

    from torchrl_wamopd.envs import ManiSkillEnv
    from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate

    out = disk.root / "eval" / "paired.json"
    env = ManiSkillEnv("PushCube-v1", obs_mode="state", action_chunk=2)
    act_dim = env.action_spec.shape[-1]
    seen: dict = {}

    def zero(obs):  # once the first unit's record is on disk, the disk fills up
        if out.is_file() and "record" not in seen:
            seen["record"], seen["units"] = _files(out.parent), PairedResult.from_json(out).units
            disk.fill(0)
        return torch.zeros(*obs.shape[:-1], 2, act_dim)

    spec = PairedSpec(lambda: env, task="PushCube-v1", seeds=[0, 1], noise_banks=[0],
                      max_macro_steps=1, close_envs=False, progress_bar=False)  # fmt: skip
    policies = {"zero": TensorDictModule(zero, ["observation"], ["action"])}
    try:
        with pytest.raises(OSError) as info:
            paired_evaluate(policies, spec, out_path=out)
        _assert_full_disk_error(info, out)
        assert [u["seed"] for u in seen["units"]] == [0]
        assert _files(out.parent) == seen["record"], "the first unit's record changed"
        disk.empty()
        resumed = paired_evaluate(policies, spec, out_path=out)
    finally:
        env.close()
    assert [u["seed"] for u in resumed.units] == [0, 1]
    assert resumed.units[0] == seen["units"][0]  # read back from the record, not rerun
    assert PairedResult.from_json(out).units == resumed.units
