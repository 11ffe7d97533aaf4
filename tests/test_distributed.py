"""Training beyond one process: data-parallel OPD under torchrun, and the Ray labelling pool."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from tensordict import TensorDict

from torchrl_wamopd.modules import LockedNoiseBank, save_lora_adapters
from torchrl_wamopd.objectives import OPDLoss
from torchrl_wamopd.trainers import OPDTrainer
from torchrl_wamopd.trainers.opd_distributed import (
    OPDDistributed,
    shard_bounds,
    term_weights,
)
from torchrl_wamopd.transforms import TeacherLabeler
from torchrl_wamopd.transforms.teacher_pool import LabelWorkerError, TeacherLabelerPool
from torchrl_wamopd.utils.ray_utils import has_ray

sys.path.insert(0, str(Path(__file__).parent))
import opd_ddp_run as run  # noqa: E402

SCRIPT = Path(__file__).parent / "opd_ddp_run.py"
ROOT = Path(__file__).resolve().parents[1]


def _torchrun(out: Path, *extra: str, restarts: int = 0) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
           "2", "--max-restarts", str(restarts), "--monitor-interval", "0.5", str(SCRIPT),
           "--out", str(out), *extra]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _max_diff(a: dict, b: dict) -> float:
    assert a.keys() == b.keys() and a
    return max(float((a[k] - b[k]).abs().max()) for k in a)


@pytest.fixture(scope="module")
def single_adapters(tmp_path_factory):
    """The one-process run (this process, no process group): 60 steps at global batch 4."""
    out = tmp_path_factory.mktemp("single")
    student, teacher = run.models()
    trainer = OPDTrainer(student, teacher, lambda: None, config=run.config(), out_dir=out,
                         progress=False, screen=False, demo_source=run.demo_source)  # fmt: skip
    assert not trainer.dist.enabled
    trainer.train()
    assert trainer.stepper.steps == 60
    save_lora_adapters(trainer.student, out / "final.safetensors")
    return load_file(out / "final.safetensors")


@pytest.fixture(scope="module")
def ddp_adapters(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp")
    _torchrun(out)
    return load_file(out / "final.safetensors"), out


def test_shards_cover_the_minibatch():
    for n in range(0, 9):
        for world in (1, 2, 3):
            bounds = [shard_bounds(n, world, r) for r in range(world)]
            assert bounds[0][0] == 0 and bounds[-1][1] == n
            assert all(a[1] == b[0] for a, b in zip(bounds, bounds[1:]))


def test_shard_weights_recompose_the_global_loss():
    """Each shard's mean, weighted by its share of term_weights, sums to the global mean."""
    from torchrl_wamopd.modules import WAMPolicy, apply_joint_lora

    student, teacher = run.models()
    apply_joint_lora(student, rank=4)
    ctx, _ = run.demo_source(7, seed=3)  # contexts 0 and 5 have no history: weight 0
    td = WAMPolicy(student, generator=torch.Generator().manual_seed(0))(ctx)
    td.set(("noise", "flow"), torch.randn(7, run.CFG.chunk, run.CFG.action_dim))
    TeacherLabeler(teacher)(td)
    loss = OPDLoss(student)
    whole = loss(td)
    wv, wa = term_weights(loss, td)
    for world in (2, 3):
        acc = {k: 0.0 for k in whole.keys()}
        for r in range(world):
            lo, hi = shard_bounds(7, world, r)
            part = loss(td[lo:hi])
            pv, pa = term_weights(loss, td[lo:hi])
            for k in acc:
                share = pv / wv if "video" in k else pa / wa
                acc[k] += float(part[k]) * share
        for k, v in acc.items():
            assert v == pytest.approx(float(whole[k]), rel=1e-5, abs=1e-7), k


def test_one_process_has_no_group():
    d = OPDDistributed.from_env("cpu") if "RANK" not in os.environ else OPDDistributed()
    assert not d.enabled and d.is_main and d.from_main(lambda: 3) == 3
    assert type(d.stepper(params=[torch.nn.Parameter(torch.zeros(1))])).__name__ == (
        "OPDOptimizationStepper"
    )


@pytest.mark.slow
def test_two_ranks_give_the_one_process_adapters(single_adapters, ddp_adapters):
    """torchrun, 2 gloo ranks, the same global batch: max |diff| <= 1e-5 after 60 steps."""
    ddp, out = ddp_adapters
    info = (out / "final.json").read_text()
    assert '"world_size": 2' in info and '"steps": 60' in info
    assert _max_diff(single_adapters, ddp) <= 1e-5
    assert sorted(p.name for p in (out / "checkpoints").glob("iter_*"))[-1] == "iter_015"


@pytest.mark.slow
def test_killed_rank_resumes_to_the_same_adapters(single_adapters, ddp_adapters, tmp_path):
    """SIGKILL rank 1 at step 30 (mid-epoch 8); torchrun restarts, every rank resumes."""
    _torchrun(tmp_path / "killed", "--kill-rank", "1", "--kill-step", "30", restarts=1)
    info = (tmp_path / "killed" / "final.json").read_text()
    assert '"restart_count": 1' in info and '"steps": 60' in info
    resumed = load_file(tmp_path / "killed" / "final.safetensors")
    assert _max_diff(ddp_adapters[0], resumed) == 0.0  # a bit-exact resume
    assert _max_diff(single_adapters, resumed) <= 1e-5


# ----------------------------------------------------------------------------- the pool
def _contexts(n: int) -> TensorDict:
    ctx, _ = run.demo_source(n, seed=11)
    ctx["macro_step"] = torch.arange(n).reshape(n, 1)
    return ctx.exclude("episode", "success")


@pytest.fixture(scope="module")
def pool():
    if not has_ray():
        pytest.skip("needs Ray")
    _, teacher = run.models()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the actors' thread count: labels are then bit-identical
    bank = LockedNoiseBank("PushCube-v1", "teacher")
    local = TeacherLabeler(teacher, noise_bank=bank, batch_size=2)
    p = TeacherLabelerPool(teacher, num_workers=2, noise_bank=bank, batch_size=2, max_restarts=1)
    for attempt in range(3):  # Ray waits 30 s for its raylet; a busy host can exceed that
        try:
            p.start()
            break
        except Exception as err:  # noqa: BLE001 -- re-raised unless it is that time-out
            p.close()
            if "timed out during startup" not in str(err) or attempt == 2:
                raise
    yield p, local
    p.close()
    torch.set_num_threads(threads)
    from torchrl_wamopd.utils.ray_utils import shutdown_ray

    shutdown_ray()


def test_trainer_builds_a_pool_lazily(tmp_path):
    student, teacher = run.models()
    trainer = OPDTrainer(student, teacher, lambda: None, config=run.config(label_workers=2),
                         out_dir=tmp_path, progress=False, screen=False,
                         demo_source=run.demo_source)  # fmt: skip
    assert isinstance(trainer.labeler, TeacherLabelerPool) and not trainer.labeler.started
    assert trainer.labeler.num_workers == 2


def _assert_same_labels(a: TensorDict, b: TensorDict) -> None:
    for key in (("teacher", "video_plan"), ("teacher", "action_chunk")):
        assert torch.equal(a[key], b[key]), key


@pytest.mark.slow
def test_pool_labels_are_bit_identical_to_the_local_labeller(pool):
    p, local = pool
    ctx = _contexts(11)  # 6 parts, the last one short
    want = local(ctx.clone())
    got = p(ctx.clone())
    _assert_same_labels(got, want)
    assert len(set(p.worker_pids())) == 2
    _assert_same_labels(p(ctx.clone()), want)  # whichever actor solves a part


def _kill_soon(pid: int, delay: float) -> threading.Thread:
    t = threading.Thread(target=lambda: (time.sleep(delay), os.kill(pid, signal.SIGKILL)))
    t.start()
    return t


@pytest.mark.slow
def test_pool_replaces_a_killed_actor_and_keeps_every_label(pool):
    p, local = pool
    p.start()  # (up already, unless the previous test closed it)
    ctx = _contexts(160)  # 80 parts
    want = local(ctx.clone())
    pid = p.worker_pids()[0]
    killer = _kill_soon(pid, 0.3)  # while its parts are in flight
    got = p(ctx.clone())
    killer.join()
    _assert_same_labels(got, want)  # Ray restarted it and retried its parts: none lost
    assert got["teacher", "action_chunk"].shape[0] == 160
    # past its restart budget the next death is named
    import ray

    new_pid = ray.get(p._actors[0].pid.remote())
    assert new_pid != pid
    killer = _kill_soon(new_pid, 0.3)
    with pytest.raises(LabelWorkerError, match=r"actor 0 \(pid \d+.*died past its 1 restart"):
        p(ctx.clone())
    killer.join()
    assert not p.started  # closed: a later call starts fresh actors
