"""Demonstrations are written all-or-nothing: a failed write keeps the folder as it was.

A generation killed while it wrote its replay buffer used to leave ``storage/`` half
written without ``demos.json``; the next generation (a resumed ``wamopd release``) then
planned and replayed every episode and failed on the first memmap file that existed.
Now every file is written under a temporary name and renamed once complete.
"""

import errno
import hashlib
import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

from torchrl_wamopd.envs.demos import generate_demos, load_demos, read_demo_metadata

KW = dict(image_size=16, progress=False)


def _digests(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}  # fmt: skip


def _torn_leftover(out):
    """What a generation killed mid-write left: part of a buffer, no ``demos.json``."""
    stale = TensorDict({"pixels": torch.full((3, 16, 16, 3), 7, dtype=torch.uint8),
                        "stale": torch.ones(3)}, batch_size=[3])  # fmt: skip
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(3, scratch_dir=out / "storage"))
    rb.extend(stale)
    rb.dumps(out)
    pixels = out / "storage" / "pixels.memmap"
    pixels.write_bytes(pixels.read_bytes()[:100])  # torn mid-episode
    (out / "notes.txt").write_text("the user's own file")


def test_a_failed_demo_write_keeps_the_folder_and_a_rerun_replaces_the_torn_buffer(
    tmp_path, monkeypatch
):
    out = tmp_path / "demos"
    _torn_leftover(out)
    before = _digests(out)
    original = TensorDictReplayBuffer.dumps

    def dumps_then_disk_full(self, path):
        original(self, path)  # the buffer's files are (all but) written...
        raise OSError(errno.ENOSPC, "No space left on device", str(path / "storage" / "x"))

    monkeypatch.setattr(TensorDictReplayBuffer, "dumps", dumps_then_disk_full)
    with pytest.raises(OSError, match=r"No space left on device \(writing storage") as info:
        generate_demos("PushCube-v1", 1, out_dir=out, **KW)
    assert info.value.errno == errno.ENOSPC
    assert info.value.filename == str(out / "storage")  # names the file at fault
    monkeypatch.setattr(TensorDictReplayBuffer, "dumps", original)
    assert _digests(out) == before, "a failed demo write changed the folder"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["storage", "writer", "buffer_metadata.json", "prefetch.pkl", "notes.txt"]
    ), "a temporary file or folder was left behind"
    with pytest.raises(ValueError, match=f"no demonstrations at {out}"):
        load_demos(out)  # the torn buffer is never read as a set

    # the resumed generation replaces the torn buffer whole (it used to fail on it)
    rb = generate_demos("PushCube-v1", 1, out_dir=out, **KW)
    meta = read_demo_metadata(out)
    loaded = load_demos(out)[:]
    assert len(rb) == len(loaded) == meta["num_transitions"]
    assert "stale" not in loaded.keys() and loaded["pixels"].shape[1:] == (16, 16, 3)
    assert torch.equal(rb[:]["pixels"], loaded["pixels"])
    assert bool(loaded["next", "info", "success"][-1]) and not (loaded["pixels"] == 7).all()
    assert (out / "notes.txt").read_text() == "the user's own file"
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp") or ".old." in p.name]
    assert json.loads((out / "storage" / "storage_metadata.json").read_text())["len"] == len(rb)
