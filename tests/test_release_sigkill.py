"""A real ``SIGKILL`` of ``wamopd release`` during teacher training, then the same command again.

The release runs in its own process (``wamopd``'s console entry point, ``main()``) on the
real simulator at a tiny size. The teacher's loop checkpoint is saved every 4 steps
(``release(checkpoint_every=...)``, 1000 from the console, set in the child for the
test); once the first one is on disk the process group gets a ``SIGKILL``. The same
command run again must finish with exactly the weights, loss curves and screening of
an uninterrupted release, and leave every file the killed run had finished as it was.
"""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from test_release_quickstart import TINY

from torchrl_wamopd.trainers.release import ReleaseConfig

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

CFG = {**TINY, "num_demos": 1, "teacher_steps": 60, "noise_scales": (1.0,),
       "temperature_seeds": (900_100,)}  # fmt: skip
EVERY = 4

# ``wamopd release ...`` as the console script runs it, the loop checkpoint every EVERY steps
_CHILD = f"""
import importlib, sys
rel = importlib.import_module("torchrl_wamopd.trainers.release")
rel.release.__kwdefaults__["checkpoint_every"] = {EVERY}
from torchrl_wamopd.cli import main
sys.argv = ["wamopd", *sys.argv[1:]]
sys.exit(main())
"""


def _command(config: Path, out: Path, demos: Path) -> list[str]:
    return [sys.executable, "-c", _CHILD, "release", "--config", str(config), "--out", str(out),
            "--demos", str(demos)]  # fmt: skip


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _run(cmd: list[str], log: Path) -> None:
    with log.open("w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=_env(), timeout=300)
    assert rc.returncode == 0, f"{' '.join(cmd[3:])} exited {rc.returncode}:\n{log.read_text()}"


def _digests(root: Path) -> dict[str, str]:
    """sha256 of every finished file under ``root`` (temporary files left aside)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and not p.name.endswith(".tmp")}  # fmt: skip


def _tensors_equal(a: Path, b: Path) -> None:
    ta, tb = load_file(a), load_file(b)
    assert ta.keys() == tb.keys(), f"{a.parent.name}: tensor names differ"
    for k in ta:
        assert torch.equal(ta[k], tb[k]), f"{a.parent.name}/{a.name}: tensor {k!r} differs"
    assert a.read_bytes() == b.read_bytes(), f"{a.parent.name}/{a.name}: file bytes differ"


def test_sigkill_during_teacher_training_resumes_to_the_uninterrupted_release(tmp_path):
    config = tmp_path / "release.json"
    config.write_text(json.dumps(ReleaseConfig(**CFG).to_dict()))
    demos = tmp_path / "demos"
    _run(_command(config, tmp_path / "whole", demos), tmp_path / "whole.log")
    demo_files = _digests(demos)

    cut = tmp_path / "cut"
    ckpt = cut / "work" / "teacher_loop.pt"
    with (tmp_path / "cut.log").open("w") as log:
        proc = subprocess.Popen(_command(config, cut, demos), stdout=log, stderr=subprocess.STDOUT,
                                env=_env(), start_new_session=True)  # fmt: skip
        try:
            deadline = time.monotonic() + 300
            while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.005)
            assert proc.poll() is None, f"the release ended before its first loop checkpoint:\n" \
                                        f"{(tmp_path / 'cut.log').read_text()}"  # fmt: skip
            assert ckpt.exists(), "no teacher loop checkpoint within 300 s"
            os.killpg(proc.pid, signal.SIGKILL)  # the child's own session: it and its children
        finally:
            if proc.poll() is None and time.monotonic() > deadline:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not (cut / "teacher" / "model.safetensors").exists(), "killed after the teacher"
    step = torch.load(ckpt, weights_only=True)["step"]
    assert step % EVERY == 0 and 0 < step < CFG["teacher_steps"]
    written = _digests(cut)  # what the killed run had finished writing
    assert "codec/codec.safetensors" in written and "release_config.json" in written

    # what a kill in the middle of a save leaves beside the checkpoint (utils.io's name)
    (cut / "work" / ".teacher_loop.pt.k1ll3d.tmp").write_bytes(b"torn")
    _run(_command(config, cut, demos), tmp_path / "resumed.log")
    after = _digests(cut)
    for name in ("release_config.json", *(f for f in written if f.startswith("codec/"))):
        assert after[name] == written[name], f"{name} was rewritten by the resumed release"
    assert _digests(demos) == demo_files, "the demonstrations changed"
    assert not ckpt.exists(), "the loop checkpoint outlived the finished teacher"
    left = [str(p.relative_to(cut)) for p in cut.rglob("*") if p.name.endswith(".tmp")]
    assert not left, f"temporary files left behind: {left}"

    whole = tmp_path / "whole"
    for stage, weights in (("codec", "codec.safetensors"), ("teacher", "model.safetensors"),
                           ("student", "model.safetensors")):  # fmt: skip
        _tensors_equal(whole / stage / weights, cut / stage / weights)
    curves = [json.loads((d / "work" / "curves.json").read_text()) for d in (whole, cut)]
    assert curves[0] == curves[1] and len(curves[0]["teacher"]) == CFG["teacher_steps"]
    cards = [json.loads((d / "card.json").read_text()) for d in (whole, cut)]
    for key in ("screening", "deployment", "teacher_gate", "plan_diagnostics"):
        assert cards[0][key] == cards[1][key], f"card.json {key!r} differs from the whole run's"
