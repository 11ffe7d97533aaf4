"""WorldActionModel / WAMPolicy / LockedNoiseBank: masking, noise replay, stop-gradient, checkpoints."""

import json
import subprocess
import sys

import pytest
import torch
from tensordict import TensorDict

from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import LockedNoiseBank, WAMPolicy, WorldActionModel, apply_joint_lora

CFG = WAMConfig(
    num_blocks=2, width=32, num_heads=2, history=3, chunk=4, action_dim=3,
    latent_channels=2, latent_size=4, plan_frames=1, proprio_dim=5, task_cond_dim=3,
)  # fmt: skip


def make_td(b=2, seed=0, mask=None):
    g = torch.Generator().manual_seed(seed)
    if mask is None:
        mask = torch.ones(b, 3, dtype=torch.bool)
    return TensorDict(
        {
            ("history", "latents"): torch.randn(b, 3, 2, 4, 4, generator=g),
            ("history", "actions"): torch.randn(b, 3, 4, 3, generator=g),
            ("history", "mask"): mask,
            "proprio": torch.randn(b, 5, generator=g),
            "task_cond": torch.randn(b, 3, generator=g),
        },
        [b],
    )


@pytest.mark.parametrize("sampler", ["euler", "consistency"])
def test_masked_history_entries_do_not_change_outputs(sampler):
    torch.manual_seed(0)
    model = WorldActionModel(CFG, sampler=sampler, video_steps=2, action_steps=2)
    mask = torch.tensor([[False, True, True], [False, False, True]])
    td1 = make_td(mask=mask)
    td2 = td1.clone()
    td2["history", "latents"][~mask] = torch.randn_like(td2["history", "latents"][~mask]) * 50
    td2["history", "actions"][~mask] = 1e3
    model(td1)
    td2["noise"] = td1["noise"].clone()
    model(td2)
    assert torch.allclose(td1["video_plan"], td2["video_plan"], atol=1e-5)
    assert torch.allclose(td1["action_chunk"], td2["action_chunk"], atol=1e-5)
    # ...while a real entry does matter
    td3 = td1.clone()
    td3["history", "latents"][:, 2] += 1
    model(td3)
    assert not torch.allclose(td1["video_plan"], td3["video_plan"])


def test_noise_replay_and_different_noise():
    model = WorldActionModel(CFG, sampler="euler", video_steps=3, action_steps=3)
    td = model(make_td(), generator=torch.Generator().manual_seed(1))
    assert td["noise", "video"].shape == (2, 1, 2, 4, 4) and td["noise", "action"].shape == (
        2,
        4,
        3,
    )
    replay = make_td()
    replay["noise"] = td["noise"].clone()
    model(replay)
    assert torch.equal(replay["video_plan"], td["video_plan"])
    assert torch.equal(replay["action_chunk"], td["action_chunk"])
    other = model(make_td(), generator=torch.Generator().manual_seed(2))
    assert not torch.allclose(other["video_plan"], td["video_plan"])
    assert not torch.allclose(other["action_chunk"], td["action_chunk"])
    # explicit noise argument wins
    eps = torch.zeros(2, 1, 2, 4, 4)
    assert torch.equal(model.plan_video(make_td(), noise=eps)["noise", "video"], eps)
    with pytest.raises(ValueError, match="noise"):
        model.plan_video(make_td(), noise=torch.zeros(2, 3))


def test_missing_key_error_names_key():
    model = WorldActionModel(CFG)
    td = make_td().exclude("proprio")
    with pytest.raises(KeyError, match="proprio"):
        model(td)


def test_normalisation_convention():
    """action_chunk is in env units; the sampler works in normalised space."""
    model = WorldActionModel(CFG, sampler="consistency")
    model.set_normalization(action_mean=torch.full((3,), 2.0), action_std=torch.full((3,), 10.0))
    td = model(make_td())
    eps = td["noise", "action"]
    ctx = model.context(td)
    a_norm = model.sample_action(ctx, td["video_plan"], eps)
    assert torch.allclose(td["action_chunk"], a_norm * 10.0 + 2.0, atol=1e-5)
    with pytest.raises(ValueError, match="action_std"):
        model.set_normalization(action_std=torch.ones(4))


def test_stop_gradient_and_shared_lora_gradients():
    torch.manual_seed(0)
    model = apply_joint_lora(WorldActionModel(CFG, sampler="consistency"), rank=2)
    # make the adapters non-trivial so gradients reach both A and B
    with torch.no_grad():
        for n, p in model.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.1)
    td = model(make_td())
    assert td["video_plan"].requires_grad
    action_loss = td["action_chunk"].pow(2).mean()
    plan = td["video_plan"]
    # the action loss sends no gradient into the plan (deployment stop-gradient)
    (g_plan,) = torch.autograd.grad(action_loss, plan, retain_graph=True, allow_unused=True)
    assert g_plan is None
    lora = [p for n, p in model.named_parameters() if "lora_" in n]
    g_act = torch.autograd.grad(action_loss, lora, allow_unused=True)
    g_vid = torch.autograd.grad(plan.pow(2).mean(), lora, allow_unused=True)
    assert sum(g.abs().sum() for g in g_act if g is not None) > 0
    assert sum(g.abs().sum() for g in g_vid if g is not None) > 0


def test_policy_writes_action_and_uses_locked_noise():
    model = WorldActionModel(CFG, sampler="consistency")
    policy = WAMPolicy(model)
    assert policy.noise_shapes == {("noise", "video"): (1, 2, 4, 4), ("noise", "action"): (4, 3)}
    bank = LockedNoiseBank("PickCube-v1", 0)
    noise = bank.batch(seeds=[0, 1], chunk_index=0, shapes=policy.noise_shapes)
    td = make_td().update(noise.clone())
    out = policy(td)
    assert out["action"].shape == (2, 4, 3)
    assert torch.equal(out["action"], out["action_chunk"])
    assert not out["action"].requires_grad
    td2 = make_td().update(noise.clone())
    assert torch.equal(policy(td2)["action"], out["action"])


@pytest.mark.parametrize("sampler", ["euler", "consistency"])
def test_policy_noise_scale_is_the_model_on_scaled_noise(sampler):
    from torchrl_wamopd.evaluation import policy_fingerprint

    model = WorldActionModel(CFG, sampler=sampler, video_steps=3, action_steps=3)
    bank = LockedNoiseBank("PickCube-v1", 0)
    noise = bank.batch(seeds=[0, 1], chunk_index=0, shapes=model.noise_shapes)
    half = WAMPolicy(model, noise_scale=0.5)
    out = half(make_td().update(noise.clone()))
    # the td holds the noise consumed, and replaying it through the plain policy is exact
    for key in model.noise_shapes:
        assert torch.equal(out[key], noise[key] * 0.5)
    plain = WAMPolicy(model)(make_td().update({k: noise[k] * 0.5 for k in model.noise_shapes}))
    assert torch.equal(out["action"], plain["action"])
    assert not torch.equal(
        out["action"], WAMPolicy(model)(make_td().update(noise.clone()))["action"]
    )
    # scale 0 is deterministic: any noise (or none) gives one chunk
    cold = WAMPolicy(model, noise_scale=0.0)
    a = cold(make_td().update(noise.clone()))["action"]
    b = cold(make_td())["action"]
    assert torch.equal(a, b)
    # fingerprints: the scale is named, the default keeps the weights' fingerprint
    assert policy_fingerprint(WAMPolicy(model, noise_scale=1.0)) == policy_fingerprint(
        WAMPolicy(model)
    )
    prints = {policy_fingerprint(WAMPolicy(model, noise_scale=s)) for s in (1.0, 0.5, 0.0)}
    assert len(prints) == 3
    for bad in (-0.1, float("nan"), float("inf"), True, "1"):
        with pytest.raises((ValueError, TypeError), match="noise_scale"):
            WAMPolicy(model, noise_scale=bad)


def test_checkpoint_roundtrip_and_errors(tmp_path):
    model = WorldActionModel(CFG, sampler="consistency")
    model.set_normalization(action_mean=torch.arange(3.0), proprio_std=torch.full((5,), 2.0))
    model.save_pretrained(tmp_path / "m")
    again = WorldActionModel.from_pretrained(tmp_path / "m")
    assert again.sampler == "consistency" and torch.equal(again.action_mean, torch.arange(3.0))
    td = model(make_td())
    td2 = make_td()
    td2["noise"] = td["noise"].clone()
    assert torch.allclose(again(td2)["action_chunk"], td["action_chunk"], atol=1e-6)
    teacher = WorldActionModel.from_pretrained(tmp_path / "m", sampler="euler", video_steps=10)
    assert teacher.sampler == "euler"
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    cfg["network"]["chunk"] = 5
    (tmp_path / "m" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="model.safetensors: key"):
        WorldActionModel.from_pretrained(tmp_path / "m")
    (tmp_path / "m" / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="config.json"):
        WorldActionModel.from_pretrained(tmp_path / "m")


def test_noise_bank_is_deterministic_across_processes():
    bank = LockedNoiseBank("PickCube-v1", 1)
    here = bank.noise(seed=7, role="video", chunk_index=3, shape=(2, 3))
    code = (
        "from torchrl_wamopd.modules import LockedNoiseBank;"
        "print(LockedNoiseBank('PickCube-v1', 1).noise(seed=7, role='video', chunk_index=3,"
        " shape=(2, 3)).flatten().tolist())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    there = torch.tensor(json.loads(out.stdout.strip().splitlines()[-1]))
    assert torch.equal(here.flatten(), there)
    assert not torch.equal(
        here,
        LockedNoiseBank("PickCube-v1", 0).noise(seed=7, role="video", chunk_index=3, shape=(2, 3)),
    )
    assert not torch.equal(here, bank.noise(seed=7, role="action", chunk_index=3, shape=(2, 3)))
