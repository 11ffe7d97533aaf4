"""The example scripts and benchmarks run end to end and print what they promise."""

import importlib.util
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import (
    WorldActionModel,
    apply_joint_lora,
    load_lora_adapters,
    lora_parameters,
)

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_custom_opd_loop_random_init(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "examples" / "custom_opd_loop.py"), "--random-init",
           "--contexts", "6", "--trajectories", "2", "--epochs", "1", "--batch-size", "2",
           "--out", str(out)]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert "collected 6 contexts: 2 episodes, 2 scenes" in proc.stdout, proc.stdout
    totals = [float(v) for v in re.findall(r"loss_total=(\S+)", proc.stdout)]
    assert len(totals) == 3, proc.stdout  # 1 epoch x 6 contexts / batch 2
    terms = [float(v) for v in re.findall(r"loss_(?:video|action|flow)=(\S+)", proc.stdout)]
    assert len(terms) == 9 and all(math.isfinite(v) for v in totals + terms), proc.stdout

    # The adapters load into a fresh JointLoRA'd student of the example's --random-init config.
    path = out / "adapters.safetensors"
    assert path.is_file()
    cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=8, patch_size=4)
    fresh = apply_joint_lora(WorldActionModel(cfg, sampler="consistency"), rank=8, alpha=16)
    load_lora_adapters(fresh, path)
    lora_b = [p for n, p in lora_parameters(fresh) if "lora_B" in n]
    assert lora_b and any(p.abs().sum() > 0 for p in lora_b)  # trained: B left its zero init


def test_labelling_throughput_smallest(capsys):
    spec = importlib.util.spec_from_file_location(
        "labelling_throughput", ROOT / "benchmarks" / "labelling_throughput.py"
    )
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    threads = torch.get_num_threads()
    try:
        res = bench.main(["--contexts", "4", "--batch-sizes", "4", "--package", "8",
                          "--opd-steps", "2", "--collect-steps", "0"])  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    printed = capsys.readouterr().out
    match = re.search(r"speed-up ratio \(best batched / one at a time\): (\S+)", printed)
    assert match, printed
    assert float(match.group(1)) > 0 and math.isclose(float(match.group(1)), res["speedup"],
                                                      rel_tol=1e-2)  # fmt: skip
    assert re.search(r"teacher share of label \+ OPD epoch: \d+\.\d%", printed), printed
    assert 0 < res["teacher_share"] < 1 and math.isnan(res["collect_s"])


@pytest.mark.slow
def test_bc_ceiling_trains_and_evaluates_on_real_demos(tmp_path, capsys):
    from torchrl_wamopd.envs import generate_demos

    generate_demos("PickCube-v1", 1, out_dir=tmp_path / "d", image_size=16, progress=False)
    spec = importlib.util.spec_from_file_location(
        "bc_ceiling", ROOT / "benchmarks" / "bc_ceiling.py"
    )
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    res = bench.main(["--demos", str(tmp_path / "d"), "--iters", "3", "--batch-size", "4",
                      "--seeds", "2", "--max-macro-steps", "2"])  # fmt: skip
    printed = capsys.readouterr().out
    assert res["episodes"] == 2 and res["demos"] == 1
    assert f"PickCube-v1: success {res['successes']}/2, grasped {res['grasped']}/2" in printed
    assert printed.count("'seed': 9000") == 2  # one row per screening seed


@pytest.mark.slow
def test_evaluate_your_policy_example():
    """Your own TorchRL module against the packaged pair, exactly paired."""
    cmd = [sys.executable, str(ROOT / "examples" / "evaluate_your_policy.py"), "--scenes", "1",
           "--banks", "0", "--max-macro-steps", "2"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert "PushCube-v1: 1 units" in proc.stdout, proc.stdout
    for name in ("released", "teacher", "yours"):
        assert re.search(rf"^  {name}\s+success\s+\d", proc.stdout, re.M), proc.stdout
    assert proc.stdout.count("exact McNemar p = ") == 2, proc.stdout
