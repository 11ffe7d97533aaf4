"""Exact-paired evaluation on the real ManiSkill env (PushCube, state mode, CPU)."""

import json

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.evaluation import PairedResult, PairedSpec, paired_evaluate
from torchrl_wamopd.modules import LockedNoiseBank

CHUNK = 4
SEEDS = [0, 1]
BANKS = [0, 1]


@pytest.fixture(scope="module")
def env():
    e = ManiSkillEnv("PushCube-v1", obs_mode="state", action_chunk=CHUNK)
    yield e
    e.close()


class _Linear(torch.nn.Module):
    """A tiny deterministic policy network: tanh(W obs), reshaped to a chunk."""

    def __init__(self, obs_dim: int, act_dim: int, seed: int):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.weight = torch.nn.Parameter(0.3 * torch.randn(CHUNK * act_dim, obs_dim, generator=g))
        self.act_dim = act_dim
        self.calls = 0
        self.fail_at: int | None = None

    def forward(self, obs):
        self.calls += 1
        if self.fail_at is not None and self.calls >= self.fail_at:
            raise KeyboardInterrupt("simulated interruption")
        return torch.tanh(obs @ self.weight.T).reshape(*obs.shape[:-1], CHUNK, self.act_dim)


def _policy(env, seed):
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    return TensorDictModule(_Linear(obs_dim, act_dim, seed), ["observation"], ["action"])


def _strip_time(result):
    return [
        {
            **{k: u[k] for k in ("task", "seed", "bank")},
            "outcomes": {
                p: {k: v for k, v in o.items() if k != "wall_s"} for p, o in u["outcomes"].items()
            },
        }
        for u in result.units
    ]


def _run(env, policies, *, out_path=None, on_step=None, **kw):
    kw.setdefault("max_macro_steps", 3)
    spec = PairedSpec(
        lambda: env, seeds=SEEDS, noise_banks=BANKS, close_envs=False, progress_bar=False, **kw
    )
    return paired_evaluate(policies, spec, out_path=out_path, on_step=on_step)


@pytest.mark.slow
def test_repeatable_and_initial_states_paired(env):
    pols = {"released": _policy(env, 0), "adapted": _policy(env, 1)}
    a = _run(env, pols)
    b = _run(env, pols)
    assert _strip_time(a) == _strip_time(b)
    assert a.tasks == ["PushCube-v1"] and len(a.units) == len(SEEDS) * len(BANKS)
    for u in a.units:
        hashes = {o["first_obs_sha256"] for o in u["outcomes"].values()}
        assert len(hashes) == 1
        for o in u["outcomes"].values():
            assert o["macro_steps"] == 3 and isinstance(o["success"], bool)
            # PushCube defines progress (goal-distance reduction) in [0, 1].
            assert o["progress"] is not None and 0.0 <= o["progress"] <= 1.0
    # Different scene seeds do give different initial states.
    assert (
        a.units[0]["outcomes"]["released"]["first_obs_sha256"]
        != (a.units[-1]["outcomes"]["released"]["first_obs_sha256"])
    )
    # The two policies act differently, so their returns differ somewhere.
    assert any(
        u["outcomes"]["released"]["return"] != u["outcomes"]["adapted"]["return"] for u in a.units
    )
    assert "| PushCube-v1 |" in a.to_markdown()


def test_identical_policies_zero_difference(env):
    pi = _policy(env, 3)
    r = _run(env, {"a": pi, "b": pi}, max_macro_steps=2)
    c = r.compare("b")
    assert c["difference"] == 0.0 and c["mcnemar_p"] == 1.0
    assert c["unit_differences"] == [0] * len(r.units)
    assert (c["ci_low"], c["ci_high"]) == (0.0, 0.0)
    for u in r.units:
        assert u["outcomes"]["a"]["return"] == u["outcomes"]["b"]["return"]


def test_perturbed_seed_breaks_pairing(env):
    pi = _policy(env, 0)
    with pytest.raises(ValueError, match=r"initial states differ.*\['b'\]"):
        _run(
            env,
            {"a": pi, "b": pi},
            max_macro_steps=1,
            seed_fn=lambda name, seed: seed + 100 if name == "b" else seed,
        )


def test_resume_skips_finished_units_and_refuses_mismatch(env, tmp_path):
    out = tmp_path / "paired.json"
    pols = {"released": _policy(env, 0), "adapted": _policy(env, 1)}
    net = pols["adapted"].module
    # Interrupt during the third unit: 2 calls (max_macro_steps=2) x 2 units done.
    net.fail_at = 2 * 2 + 1
    with pytest.raises(KeyboardInterrupt):
        _run(env, pols, max_macro_steps=2, out_path=out)
    saved = json.loads(out.read_text())
    assert [(u["seed"], u["bank"]) for u in saved["units"]] == [(0, 0), (0, 1)]

    net.fail_at, net.calls = None, 0
    resumed = _run(env, pols, max_macro_steps=2, out_path=out)
    assert net.calls == 2 * 2  # only the two unfinished units ran
    fresh = _run(env, pols, max_macro_steps=2)
    assert _strip_time(resumed) == _strip_time(fresh)
    assert PairedResult.from_json(out).units == resumed.units

    with pytest.raises(ValueError, match="max_macro_steps"):
        _run(env, pols, max_macro_steps=3, out_path=out)
    with torch.no_grad():
        net.weight.add_(1.0)  # same name, different weights
    with pytest.raises(ValueError, match="policy_fingerprints"):
        _run(env, pols, max_macro_steps=2, out_path=out)


class _NoisePolicy(torch.nn.Module):
    """A policy that, like ``WAMPolicy``, consumes ``("noise", "video")`` / ``("noise", "action")``."""

    def __init__(self, act_dim):
        super().__init__()
        # Same shape on purpose: the two streams must still be independent draws.
        self.noise_shapes = {
            ("noise", "video"): (CHUNK, act_dim),
            ("noise", "action"): (CHUNK, act_dim),
        }
        self.seen = []

    def forward(self, td):
        self.seen.append((td.get(("noise", "video")).clone(), td.get(("noise", "action")).clone()))
        td.set("action", 0.2 * td.get(("noise", "action")).clamp(-1, 1))
        return td


def test_locked_noise_is_fed_identically(env):
    act_dim = env.action_spec.shape[-1]
    a, b = _NoisePolicy(act_dim), _NoisePolicy(act_dim)
    r = _run(env, {"a": a, "b": b}, max_macro_steps=2)
    assert len(a.seen) == len(b.seen) == 2 * len(r.units)
    for (va, aa), (vb, ab) in zip(a.seen, b.seen):
        assert torch.equal(va, vb) and torch.equal(aa, ab)
        assert not torch.equal(va, aa)
    # Exactly the LockedNoiseBank draw for (task, bank, seed, stream, chunk).
    i = 0
    for u in r.units:
        bank = LockedNoiseBank("PushCube-v1", u["bank"])
        for k in range(2):
            want = bank.noise(seed=u["seed"], role="action", chunk_index=k, shape=(CHUNK, act_dim))
            assert torch.equal(a.seen[i][1], want.unsqueeze(0))
            i += 1
    assert not torch.equal(a.seen[0][1], a.seen[2][1])  # the bank changes the noise
    assert r.compare("b")["mcnemar_p"] == 1.0


class _PlanPolicy(torch.nn.Module):
    """Writes an action and a "video plan" latent derived from the frame (rgb mode)."""

    def __init__(self, act_dim, shift):
        super().__init__()
        self.act_dim, self.shift = act_dim, shift

    def forward(self, td):
        px = td.get("pixels").float() / 255.0  # [1, S, S, 3]
        td.set("video_plan", (px.movedim(-1, -3) + self.shift).clamp(0, 1).unsqueeze(1))
        td.set("action", torch.zeros(*td.batch_size, CHUNK, self.act_dim))
        return td


@pytest.mark.slow
def test_evaluate_then_report_with_plan_strips(tmp_path):
    from torchrl_wamopd.evaluation import PlanStripRecorder, write_report

    env = ManiSkillEnv("PushCube-v1", obs_mode="rgb", image_size=32, action_chunk=CHUNK)
    act_dim = env.action_spec.shape[-1]
    teacher = _PlanPolicy(act_dim, 0.3)
    rec = PlanStripRecorder(
        "student",
        decode=lambda z: z,  # the latent *is* a float image here; the codec decodes in real use
        teacher_plan=lambda td: teacher(td).get("video_plan"),
        max_units=1,
    )
    spec = PairedSpec(lambda: env, seeds=[0], noise_banks=[0, 1], max_macro_steps=3,
                      progress_bar=False)  # fmt: skip
    r = paired_evaluate(
        {"released": _PlanPolicy(act_dim, 0.0), "student": _PlanPolicy(act_dim, 0.1)},
        spec,
        out_path=tmp_path / "paired.json",
        on_step=rec,
    )
    write_report(r, tmp_path)
    rec.save(tmp_path / "plan_strips")
    assert len(r.units) == 2
    assert {p.name for p in tmp_path.iterdir()} >= {"paired.json", "paired.md", "paired.png"}
    strips = sorted((tmp_path / "plan_strips").iterdir())
    assert [p.name for p in strips] == ["plan_strip_PushCube-v1_seed0_bank0.png"]
    rows = rec.strips[("PushCube-v1", 0, 0)]
    assert list(rows) == ["student plan", "teacher plan", "real next frame"]
    assert all(v.shape == (3, 32, 32, 3) and v.dtype == np.uint8 for v in rows.values())
