"""Parallel paired evaluation: process workers give the serial per-unit outcomes."""

import json
import os

import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.evaluation import PairedResult, PairedSpec, paired_evaluate
from torchrl_wamopd.evaluation.workers import EvaluationWorkerError

CHUNK = 4
SEEDS = [0, 1]
BANKS = [0, 1]
OBS_DIM, ACT_DIM = 35, 8  # PushCube-v1 state / pd_joint_pos (checked below)


def _env_fn():
    return ManiSkillEnv("PushCube-v1", obs_mode="state", action_chunk=CHUNK)


class _Linear(torch.nn.Module):
    """Deterministic tanh(W obs) chunk policy; ``die_on_call`` kills its process."""

    def __init__(self, seed: int, die_on_call: int | None = None):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.weight = torch.nn.Parameter(0.3 * torch.randn(CHUNK * ACT_DIM, OBS_DIM, generator=g))
        self.die_on_call = die_on_call
        self.calls = 0

    def forward(self, obs):
        self.calls += 1
        if self.die_on_call is not None and self.calls >= self.die_on_call:
            os._exit(7)  # a crash without a Python exception, as a simulator segfault
        return torch.tanh(obs @ self.weight.T).reshape(*obs.shape[:-1], CHUNK, ACT_DIM)


class _Slow(torch.nn.Module):
    """A zero-action policy that takes ``delay`` seconds per call."""

    def __init__(self, delay: float):
        super().__init__()
        self.delay = delay

    def forward(self, obs):
        import time

        time.sleep(self.delay)
        return torch.zeros(*obs.shape[:-1], CHUNK, ACT_DIM)


class _NoiseEcho(torch.nn.Module):
    """A WAMPolicy-like policy: its action is the locked action noise it was fed."""

    noise_shapes = {("noise", "video"): (2, 3), ("noise", "action"): (CHUNK, ACT_DIM)}

    def forward(self, td):
        td.set("action", 0.2 * td.get(("noise", "action")).clamp(-1, 1))
        return td


def _policies(**kw):
    return {
        "adapted": TensorDictModule(_Linear(1, **kw), ["observation"], ["action"]),
        "noisy": _NoiseEcho(),
    }


def _strip(units):
    return [
        {
            **{k: u[k] for k in ("task", "seed", "bank")},
            "outcomes": {
                p: {k: v for k, v in o.items() if k != "wall_s"} for p, o in u["outcomes"].items()
            },
        }
        for u in units
    ]


def _run(policies, seeds=SEEDS, banks=BANKS, *, out_path=None, on_step=None, **kw):
    spec = PairedSpec(
        _env_fn,
        task="PushCube-v1",
        seeds=seeds,
        noise_banks=banks,
        max_macro_steps=3,
        progress_bar=False,
        **kw,
    )
    return paired_evaluate(policies, spec, out_path=out_path, on_step=on_step)


@pytest.fixture(scope="module")
def serial():
    env = _env_fn()
    assert env.observation_spec["observation"].shape[-1] == OBS_DIM
    assert env.action_spec.shape[-1] == ACT_DIM
    env.close()
    return _run(_policies())


def test_process_backend_equals_serial(serial):
    par = _run(_policies(), backend="process", num_workers=2)
    assert _strip(par.units) == _strip(serial.units)  # same order, hashes, outcomes
    assert [(u["seed"], u["bank"]) for u in par.units] == [(s, b) for s in SEEDS for b in BANKS]
    for u in par.units:
        for o in u["outcomes"].values():
            assert o["success_once"] == o["success"]
            assert isinstance(o["success_at_end"], bool)
    assert par.summary() == serial.summary()


@pytest.mark.slow
def test_a_worker_told_to_stop_while_another_runs_is_not_a_death():
    """3 equal units on 2 workers: one worker is out of work while the last unit runs."""
    slow = {"slow": TensorDictModule(_Slow(0.5), ["observation"], ["action"])}
    res = _run(slow, backend="process", num_workers=2, seeds=[0, 1, 2], banks=[0])
    assert [u["seed"] for u in res.units] == [0, 1, 2]


def test_bad_backend_and_workers():
    pols = _policies()
    with pytest.raises(ValueError, match=r"backend must be one of .*'threads'"):
        _run(pols, backend="threads")
    with pytest.raises(ValueError, match="num_workers"):
        _run(pols, backend="process", num_workers=0)
    with pytest.raises(ValueError, match="backend='serial'.*num_workers=2"):
        _run(pols, num_workers=2)
    with pytest.raises(ValueError, match="on_step"):
        _run(pols, backend="process", num_workers=2, on_step=lambda **kw: None)
    with pytest.raises(ValueError, match="fork"):
        _run(pols, backend="process", num_workers=2, start_method="fork")


def test_ray_backend_missing_is_named(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # an environment without Ray
    with pytest.raises(ImportError, match=r"backend='ray' needs Ray.*pip install -e '\.\[ray\]'"):
        _run(_policies(), backend="ray", num_workers=2)


@pytest.mark.slow
def test_worker_exception_is_reraised_with_its_unit():
    pol = _policies()["adapted"]
    with pytest.raises(ValueError, match=r"initial states differ") as info:
        _run(
            {"a": pol, "b": pol},
            backend="process",
            num_workers=1,
            seed_fn=lambda name, seed: seed + 100 if name == "b" else seed,
        )
    notes = "\n".join(getattr(info.value, "__notes__", []))
    assert "evaluation worker" in notes and "seed=" in notes


@pytest.mark.slow
def test_killed_worker_is_named_and_resume_loses_nothing(serial, tmp_path):
    out = tmp_path / "paired.json"
    # The worker's copy of "adapted" dies on its 5th call: in its second unit (3 calls per
    # episode), after its first unit was reported. The resume runs on two workers.
    with pytest.raises(EvaluationWorkerError, match=r"worker 0 \(pid \d+.*exit code 7.*seed="):
        _run(_policies(die_on_call=5), backend="process", num_workers=1, out_path=out)
    saved = json.loads(out.read_text())["units"]
    assert [(u["seed"], u["bank"]) for u in saved] == [(0, 0)]  # the first unit only
    resumed = _run(_policies(), backend="process", num_workers=2, out_path=out)
    assert _strip(resumed.units) == _strip(serial.units)
    # the finished units were reused as they were (their wall times included), not re-run
    by_key = {(u["seed"], u["bank"]): u for u in resumed.units}
    for u in saved:
        assert by_key[(u["seed"], u["bank"])] == u
    assert PairedResult.from_json(out).units == resumed.units


@pytest.mark.slow
def test_wam_eval_with_workers_equals_one_process(tmp_path):
    """The ``wamopd eval --workers N`` path: WAM policies, rgb env, plan strips."""
    from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
    from torchrl_wamopd.modules import WorldActionModel
    from torchrl_wamopd.workflows import save_plan_strips, wam_spec

    cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                    latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
    torch.manual_seed(0)
    codec = FrameAutoencoder(hidden=4).freeze()
    teacher = WorldActionModel(cfg, sampler="euler", video_steps=2, action_steps=2)
    student = WorldActionModel(cfg, sampler="consistency")
    kw = dict(seeds=[5, 6], banks=(0, 1), max_macro_steps=2, progress=False)
    models = {"teacher": teacher, "released": student}

    def evaluate(out, workers):
        spec = wam_spec("PushCube-v1", codec, cfg, workers=workers, **kw)
        with torch.no_grad():
            res = paired_evaluate(models, spec, reference="released", out_path=out / "paired.json")
        save_plan_strips(models["released"], "released", spec, codec=codec,
                         teacher=teacher, out_dir=out, units=2)  # fmt: skip
        return res

    one = evaluate(tmp_path / "one", 1)
    two = evaluate(tmp_path / "two", 2)
    assert _strip(two.units) == _strip(one.units)
    for d in ("one", "two"):
        strips = sorted(p.name for p in (tmp_path / d / "plan_strips").iterdir())
        assert strips == [f"plan_strip_PushCube-v1_seed5_bank{b}.png" for b in (0, 1)]
    with pytest.raises(ValueError, match="workers"):
        wam_spec("PushCube-v1", codec, cfg, workers=0, **kw)


@pytest.mark.slow
def test_fresh_scene_makes_episodes_independent_of_env_history():
    """ManiSkill's CPU sim carries state across seeded resets; rebuilding the scene does not.

    Measured with the released PushCube-v1 student (8 macro-steps): the return of seed
    1000001 is 12.8777 in a fresh env and 12.8804 after one earlier episode, with the
    same first observation. With ``fresh_scene`` it is the fresh-env value every time.
    """
    from torchrl_wamopd.evaluation.runner import UnitRunner
    from torchrl_wamopd.modules import WAMPolicy
    from torchrl_wamopd.releases import Release

    release = Release.load("PushCube-v1")
    student = release.student
    env_fn = release.env_fn(max_macro_steps=8)

    def returns(fresh):
        r = UnitRunner({"s": WAMPolicy(student)}, {"T": env_fn}, max_macro_steps=8,
                       fresh_scene=fresh)  # fmt: skip
        try:
            first = r.run("T", 1_000_001, 0)["outcomes"]["s"]
            r.run("T", 1_000_000, 1)
            again = r.run("T", 1_000_001, 0)["outcomes"]["s"]
        finally:
            r.close()
        assert first["first_obs_sha256"] == again["first_obs_sha256"]
        return first["return"], again["return"]

    a, b = returns(True)
    assert a == b
    print("fresh_scene=False:", returns(False), "fresh_scene=True:", (a, b))
