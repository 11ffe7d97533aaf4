"""Ray backends on one local cluster per module: paired evaluation on actors, OPD collection.

``serial == ray`` per-unit outcomes on a small real evaluation, a killed actor
named with its unit and a resume that loses no finished unit, and one OPD collection
through TorchRL's ``RayCollector`` shaped like the local one, and a ``SIGKILL``-ed
collection actor named by a typed error, every checkpoint kept. Skipped without Ray
(``pip install -e ".[ray]"``; ``make install`` installs it).
"""

import hashlib
import json
import os
import signal

import pytest
from torchrl.envs import Transform

pytest.importorskip("ray")

from test_parallel_eval import _policies, _run, _strip  # noqa: E402

from torchrl_wamopd.evaluation import PairedResult  # noqa: E402
from torchrl_wamopd.evaluation.workers import EvaluationWorkerError  # noqa: E402
from torchrl_wamopd.utils.ray_utils import cluster_cpus, init_ray, shutdown_ray  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


@pytest.fixture(scope="module")
def ray_cluster():
    """One local 2-CPU cluster for the module, shut down after it."""
    import ray

    assert init_ray(num_cpus=2), "a Ray cluster was already running"
    node = ray.nodes()[0]
    assert node["NodeManagerAddress"] == "127.0.0.1"  # registered on loopback
    yield ray
    shutdown_ray()
    assert not ray.is_initialized()


@pytest.fixture(scope="module")
def serial():
    return _run(_policies())


def test_ray_gives_the_serial_units(ray_cluster, serial):
    """(``serial == process`` is ``test_parallel_eval``'s; not run again here.)"""
    on_ray = _run(_policies(), backend="ray", num_workers=2)
    assert _strip(on_ray.units) == _strip(serial.units)  # order, hashes, outcomes
    assert on_ray.summary() == serial.summary()
    assert ray_cluster.is_initialized()  # a running cluster is used and left running
    assert cluster_cpus() == 2.0


def test_ray_actor_exception_is_reraised_with_its_unit(ray_cluster):
    pol = _policies()["adapted"]
    with pytest.raises(ValueError, match=r"initial states differ") as info:
        _run(
            {"a": pol, "b": pol},
            backend="ray",
            num_workers=1,
            seeds=[0],
            banks=[0],
            seed_fn=lambda name, seed: seed + 100 if name == "b" else seed,
        )
    notes = "\n".join(getattr(info.value, "__notes__", []))
    assert "evaluation Ray actor" in notes and "seed=" in notes


def test_killed_ray_actor_is_named_and_resume_loses_nothing(ray_cluster, serial, tmp_path):
    out = tmp_path / "paired.json"
    # The actor's copy of "adapted" exits on its 5th call: in its second unit (3 calls
    # per episode), after its first unit was reported.
    with pytest.raises(EvaluationWorkerError, match=r"Ray actor 0 \(pid \d+\) died while.*seed="):
        _run(_policies(die_on_call=5), backend="ray", num_workers=1, out_path=out)
    saved = json.loads(out.read_text())["units"]
    assert [(u["seed"], u["bank"]) for u in saved] == [(0, 0)]  # the first unit only
    resumed = _run(_policies(), backend="ray", num_workers=2, out_path=out)
    assert _strip(resumed.units) == _strip(serial.units)
    by_key = {(u["seed"], u["bank"]): u for u in resumed.units}
    for u in saved:  # reused as they were (wall times included), not re-run
        assert by_key[(u["seed"], u["bank"])] == u
    assert PairedResult.from_json(out).units == resumed.units


def test_more_actors_than_cluster_cpus_is_refused(ray_cluster):
    with pytest.raises(ValueError, match=r"3 actors.*cluster has 2 CPUs"):
        _run(_policies(), backend="ray", num_workers=3, seeds=[0, 1, 2], banks=[0])


def test_opd_collection_through_ray_collector_matches_local(ray_cluster, tmp_path):
    """``OPDConfig(collector_backend="ray")`` collects what "local" collects."""
    import torch

    from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
    from torchrl_wamopd.modules import WorldActionModel, lora_parameters
    from torchrl_wamopd.trainers import OPDConfig, OPDTrainer
    from torchrl_wamopd.transforms import make_wam_env

    cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                    latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
    torch.manual_seed(0)
    codec = FrameAutoencoder(hidden=4).freeze()

    def env_fn():  # 6 contexts / 2 trajectories = 3 macro-steps
        return make_wam_env("PushCube-v1", codec=codec, config=cfg, max_macro_steps=3)

    batches = {}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the actor: the same float reductions
    try:
        for backend in ("local", "ray"):
            torch.manual_seed(1)
            student = WorldActionModel(cfg, sampler="consistency")
            teacher = WorldActionModel(cfg, sampler="euler", video_steps=2, action_steps=2)
            conf = OPDConfig(task="PushCube-v1", contexts=6, num_trajectories=2,
                             screening_seeds=(), calibration_trajectories=0,
                             collector_backend=backend)  # fmt: skip
            trainer = OPDTrainer(student, teacher, env_fn, config=conf, progress=False,
                                 out_dir=tmp_path / backend, screen=False)  # fmt: skip
            g = torch.Generator().manual_seed(2)
            with torch.no_grad():  # "trained" adapters (B starts at 0: LoRA would be a no-op)
                for _, p in lora_parameters(student):
                    p.add_(0.05 * torch.randn(p.shape, generator=g))
            batches[backend] = trainer.rollout_contexts(frames=6, seed=3)
    finally:
        torch.set_num_threads(threads)
    local, remote = batches["local"], batches["ray"]
    assert remote.shape == local.shape == torch.Size([6])
    assert set(remote.keys(True, True)) == set(local.keys(True, True))
    for key in local.keys(True, True):
        assert remote.get(key).shape == local.get(key).shape, key
        assert remote.get(key).dtype == local.get(key).dtype, key
    # The actor ran the student's current weights (adapters included) on the same scene seeds and
    # noise: the contexts are those of the local collector, bit for bit.
    for key in local.keys(True, True):
        assert torch.equal(remote.get(key), local.get(key)), key
    assert ray_cluster.is_initialized()
    with pytest.raises(ValueError, match="collector_backend"):
        OPDConfig(collector_backend="threads")


class _SigkillOnStep(Transform):
    """Sends ``SIGKILL`` to its own process at its ``n``-th env step, unless that process
    is ``driver_pid`` (pytest's): the Ray actor that collects dies mid-collection."""

    def __init__(self, n: int, driver_pid: int):
        super().__init__()
        self.n, self.driver_pid, self.steps = n, driver_pid, 0

    def _step(self, tensordict, next_tensordict):
        self.steps += 1
        if self.steps >= self.n and os.getpid() != self.driver_pid:
            os.kill(os.getpid(), signal.SIGKILL)
        return next_tensordict


def test_killed_opd_collection_actor_is_named_and_resume_loses_nothing(ray_cluster, tmp_path):
    """A collection actor killed mid-round: a typed error naming it, no checkpoint lost, and
    a resume that ends where an uninterrupted run does."""
    import torch

    from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
    from torchrl_wamopd.modules import WorldActionModel, lora_state_dict
    from torchrl_wamopd.trainers import OPDConfig, OPDTrainer
    from torchrl_wamopd.trainers.opd_source import CollectionWorkerError
    from torchrl_wamopd.transforms import make_wam_env

    cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                    latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
    torch.manual_seed(0)
    codec = FrameAutoencoder(hidden=4).freeze()
    driver = os.getpid()

    def env_fn():  # 6 contexts / 2 trajectories = 3 macro-steps
        return make_wam_env("PushCube-v1", codec=codec, config=cfg, max_macro_steps=3)

    def killing_env_fn():  # the actor's process dies at its 2nd of 6 steps
        return env_fn().append_transform(_SigkillOnStep(2, driver))

    def trainer(make_env, out, *, backend="ray", resume=False):
        torch.manual_seed(1)
        student = WorldActionModel(cfg, sampler="consistency")
        teacher = WorldActionModel(cfg, sampler="euler", video_steps=2, action_steps=2)
        conf = OPDConfig(task="PushCube-v1", mode="iterative", rounds=2, contexts=6,
                         num_trajectories=2, epochs=1, batch_size=2, lr=1e-3,
                         screening_seeds=(), calibration_trajectories=0,
                         collector_backend=backend)  # fmt: skip
        return OPDTrainer(student, teacher, make_env, config=conf, progress=False,
                          out_dir=out, screen=False, resume=resume)  # fmt: skip

    def digests(root):
        return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.rglob("*")) if p.is_file()}  # fmt: skip

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the actor: the same float reductions
    try:
        run = tmp_path / "run"
        first = trainer(env_fn, run, backend="local")  # round 0 here, the rest on Ray actors
        first.train(max_iterations=1)
        assert first.iteration == 1
        saved = digests(first.checkpoint_dir)
        assert saved, "no checkpoint written"
        with pytest.raises(CollectionWorkerError, match=r"OPD collection Ray actor 0 \(RayCollector "
                           r"worker, pid \d+, actor id [0-9a-f]+\) died while collecting 6 contexts "
                           r"of round 1 \(seed=\d+\)") as info:  # fmt: skip
            trainer(killing_env_fn, run, resume=True).train()
        assert isinstance(info.value.__cause__, ray_cluster.exceptions.RayActorError)
        assert digests(first.checkpoint_dir) == saved, "a checkpoint changed"
        resumed = trainer(env_fn, run, resume=True)
        assert resumed.iteration == 1
        resumed.train()
        assert resumed.iteration == 2
        changes = json.loads((run / "extensions.json").read_text())
        assert [c["collector_backend"] for c in changes] == [["local", "ray"]]  # once, then equal
        whole = trainer(env_fn, tmp_path / "local", backend="local")  # the same contexts
        whole.train()
    finally:
        torch.set_num_threads(threads)
    a, b = lora_state_dict(whole.student), lora_state_dict(resumed.student)
    assert a and a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), f"adapter {k} differs from the uninterrupted run's"
    assert ray_cluster.is_initialized()
