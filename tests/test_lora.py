"""JointLoRA: scope, identity at init, adapters-only reload, merge."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import (
    WorldActionModel,
    apply_joint_lora,
    has_lora,
    load_lora_adapters,
    lora_parameters,
    merge_lora,
    save_lora_adapters,
    trainable_parameters,
)

CFG = WAMConfig(
    num_blocks=2, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
    latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3,
)  # fmt: skip


def make_td(b=2):
    g = torch.Generator().manual_seed(0)
    return TensorDict(
        {
            ("history", "latents"): torch.randn(b, 2, 2, 4, 4, generator=g),
            ("history", "actions"): torch.randn(b, 2, 2, 3, generator=g),
            ("history", "mask"): torch.ones(b, 2, dtype=torch.bool),
            "proprio": torch.randn(b, 4, generator=g),
            "task_cond": torch.randn(b, 3, generator=g),
            ("noise", "video"): torch.randn(b, 1, 2, 4, 4, generator=g),
            ("noise", "action"): torch.randn(b, 2, 3, generator=g),
        },
        [b],
    )


def base_model(seed=0):
    torch.manual_seed(seed)
    return WorldActionModel(CFG, sampler="consistency")


def test_fresh_lora_is_identity_and_scoped():
    model = base_model()
    ref = model(make_td())
    apply_joint_lora(model, rank=4)
    out = model(make_td())
    assert torch.allclose(out["action_chunk"], ref["action_chunk"], atol=1e-6)
    assert torch.allclose(out["video_plan"], ref["video_plan"], atol=1e-6)
    names = [n for n, _ in trainable_parameters(model)]
    assert names and all(".blocks." in n and "lora_" in n for n in names)
    adapted = {n.rsplit(".lora_", 1)[0] for n in names}
    expected = {f"network.blocks.{i}.{t}" for i in range(2) for t in
                ("attn.q", "attn.k", "attn.v", "attn.o", "mlp.fc1", "mlp.fc2")}  # fmt: skip
    assert adapted == expected
    with pytest.raises(ValueError, match="already"):
        apply_joint_lora(model)


def test_blocks_subset_and_bad_blocks():
    model = apply_joint_lora(base_model(), rank=2, blocks=[1])
    assert all(".blocks.1." in n for n, _ in lora_parameters(model))
    with pytest.raises(ValueError, match="blocks"):
        apply_joint_lora(base_model(), blocks=[5])


def test_trained_adapters_reload_into_fresh_base_and_merge(tmp_path):
    model = apply_joint_lora(base_model(), rank=2)
    opt = torch.optim.Adam([p for _, p in trainable_parameters(model)], lr=1e-2)
    for _ in range(3):
        td = model(make_td())
        loss = td["action_chunk"].pow(2).mean() + td["video_plan"].pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        trained = model(make_td())
    path = save_lora_adapters(model, tmp_path / "adapters.safetensors")
    fresh = apply_joint_lora(base_model(), rank=2)
    load_lora_adapters(fresh, path)
    with torch.no_grad():
        again = fresh(make_td())
        assert torch.allclose(again["action_chunk"], trained["action_chunk"], atol=1e-5)
        merge_lora(fresh)
        assert not has_lora(fresh)
        merged = fresh(make_td())
    assert torch.allclose(merged["action_chunk"], trained["action_chunk"], atol=1e-4)
    # the full checkpoint of an adapted model is saved merged and loads into a plain model
    model.save_pretrained(tmp_path / "full")
    plain = WorldActionModel.from_pretrained(tmp_path / "full")
    with torch.no_grad():
        assert torch.allclose(plain(make_td())["action_chunk"], trained["action_chunk"], atol=1e-4)
    wrong_rank = apply_joint_lora(base_model(), rank=3)
    with pytest.raises(ValueError, match="adapters.safetensors"):
        load_lora_adapters(wrong_rank, path)
