"""The example scripts and benchmarks run end to end and print what they promise."""

import importlib.util
import json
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


def _benchmark(name: str):
    """Import ``benchmarks/<name>.py`` as a module."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def _main_keeping_threads(bench, argv):
    """``bench.main(argv)``, restoring torch's thread count the script sets."""
    threads = torch.get_num_threads()
    try:
        return bench.main(argv)
    finally:
        torch.set_num_threads(threads)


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
    bench = _benchmark("labelling_throughput")
    res = _main_keeping_threads(bench, ["--contexts", "4", "--batch-sizes", "4", "--package", "8",
                                        "--opd-steps", "2", "--collect-steps", "0"])  # fmt: skip
    printed = capsys.readouterr().out
    match = re.search(r"speed-up ratio \(best batched / one at a time\): (\S+)", printed)
    assert match, printed
    assert float(match.group(1)) > 0 and math.isclose(float(match.group(1)), res["speedup"],
                                                      rel_tol=1e-2)  # fmt: skip
    assert re.search(r"teacher share of label \+ OPD epoch: \d+\.\d%", printed), printed
    assert 0 < res["teacher_share"] < 1 and math.isnan(res["collect_s"])


def test_input_checks_smallest(capsys):
    bench = _benchmark("input_checks")
    res = _main_keeping_threads(bench, ["--tiny", "--repeats", "1"])
    printed = capsys.readouterr().out
    for name, short in (("policy forward", "policy"), ("OPD forward + backward", "opd")):
        match = re.search(rf"{re.escape(name)}: median checked +\S+ ms.*\n  ratio checked / "
                          rf"unchecked (\S+)x", printed)  # fmt: skip
        assert match, printed
        assert math.isclose(float(match.group(1)), res[f"{short} ratio"], rel_tol=1e-2)
        assert res[f"{short} checks_s"] > 0  # the shipped checks ran (and were timed)
    assert re.search(r"input checks on the hot path: (PASS|FAIL)$", printed, re.M), printed
    # the script's patches are undone: the package refuses NaN again
    td = bench.make_inputs(bench.TINY, 1, 0)
    td["proprio"][0, 0] = float("nan")
    with pytest.raises(ValueError, match="'proprio' holds NaN or inf"):
        WorldActionModel(bench.TINY, sampler="consistency")(td)


@pytest.mark.slow
def test_bc_ceiling_trains_and_evaluates_on_real_demos(tmp_path, capsys):
    from torchrl_wamopd.envs import generate_demos

    generate_demos("PickCube-v1", 1, out_dir=tmp_path / "d", image_size=16, progress=False)
    bench = _benchmark("bc_ceiling")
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


@pytest.mark.slow
def test_opd_on_trainer_hook_records_every_optimiser_step(tmp_path):
    """The user's post_optim_log hook sees each optimiser step once; adapters are saved."""
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "examples" / "opd_on_trainer.py"), "--contexts", "4",
           "--trajectories", "2", "--rounds", "2", "--epochs", "1", "--batch-size", "2",
           "--no-screen", "--out", str(out)]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert "iterative OPD, 2 rounds x 4 contexts from 2 trajectories" in proc.stdout, proc.stdout
    hook = re.findall(r"^hook: step +(\d+) round (\d) adapter_norm=(\S+) lora_B_norm=(\S+) "
                      r"loss=(\S+)$", proc.stdout, re.M)  # fmt: skip
    # the buffer aggregates: round 1 trains on 4 contexts (2 steps), round 2 on 8 (4 steps)
    assert [int(h[0]) for h in hook] == [1, 2, 3, 4, 5, 6], proc.stdout
    assert [int(h[1]) for h in hook] == [1, 1, 2, 2, 2, 2], proc.stdout
    values = [float(v) for h in hook for v in h[2:]]
    assert all(math.isfinite(v) for v in values), proc.stdout
    b_norms = [float(h[3]) for h in hook]
    assert b_norms[0] > 0 and len(set(b_norms)) == len(b_norms), proc.stdout  # every step moved B
    assert "hook recorded 6 optimiser steps (trainer: 6)" in proc.stdout, proc.stdout
    records = json.loads((out / "hook_records.json").read_text())
    assert [r["step"] for r in records] == [1, 2, 3, 4, 5, 6]
    assert [round(r["loss"], 5) for r in records] == [float(h[4]) for h in hook]

    # the trainer's adapters: every round checkpointed, the selected one copied out
    selected = out / "selected" / "adapters.safetensors"
    assert f"adapters: {selected}" in proc.stdout, proc.stdout
    assert selected.is_file()
    assert (out / "checkpoints" / "iter_002" / "adapters.safetensors").is_file()


@pytest.mark.slow
def test_ppo_baseline_example_trains_and_evaluates():
    """PPO from scratch in one file: a finite loss per update, a success rate, repeatable."""
    cmd = [sys.executable, str(ROOT / "examples" / "ppo_baseline.py"), "--frames", "128",
           "--frames-per-batch", "64", "--epochs", "2", "--minibatches", "4",
           "--eval-seeds", "2", "--seed", "3"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    updates = re.findall(r"^update +(\d+) frames +(\d+) steps +(\d+) loss_objective=(\S+) "
                         r"loss_critic=(\S+) kl=(\S+)", proc.stdout, re.M)  # fmt: skip
    assert [(int(u[0]), int(u[1])) for u in updates] == [(1, 64), (2, 128)], proc.stdout
    # at most 2 epochs x 4 minibatches; the first epoch always runs
    assert all(4 <= int(u[2]) <= 8 for u in updates), proc.stdout
    assert all(math.isfinite(float(v)) for u in updates for v in u[3:]), proc.stdout
    match = re.search(r"eval on 2 held-out scene seeds 1000000\.\.1000001: "
                      r"success_rate=(\S+) \((\d)/2\)", proc.stdout)  # fmt: skip
    assert match, proc.stdout
    assert 0.0 <= float(match.group(1)) <= 1.0
    assert float(match.group(1)) == int(match.group(2)) / 2

    # explicit seeds: the same command prints the same numbers
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert again.returncode == 0, again.stderr[-4000:]

    def numbers(out):  # the update and evaluation lines (TorchRL's log lines carry times)
        return [ln for ln in out.splitlines() if ln.startswith(("update ", "eval on "))]

    assert numbers(again.stdout) == numbers(proc.stdout), (proc.stdout, again.stdout)
