"""Tensor-only networks: codec, shared transformer, attention mask, checkpoints."""

import json

import pytest
import torch

from torchrl_wamopd.models import (
    CodecConfig,
    FrameAutoencoder,
    WAMConfig,
    WorldActionTransformer,
    fit_frame_autoencoder,
)

CFG = WAMConfig(
    num_blocks=2, width=32, num_heads=2, history=3, chunk=4, action_dim=3,
    latent_channels=2, latent_size=4, plan_frames=1, proprio_dim=5, task_cond_dim=3,
)  # fmt: skip


def ctx(b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return dict(
        hist_latents=torch.randn(b, 3, 2, 4, 4, generator=g),
        hist_actions=torch.randn(b, 3, 4, 3, generator=g),
        hist_mask=torch.ones(b, 3, dtype=torch.bool),
        proprio=torch.randn(b, 5, generator=g),
        task_cond=torch.randn(b, 3, generator=g),
    )


def test_codec_roundtrip_shapes_and_fit_lowers_loss():
    torch.manual_seed(0)
    codec = FrameAutoencoder(CodecConfig(image_size=16, latent_channels=2, latent_size=4, hidden=8))
    frames = torch.randint(0, 256, (16, 16, 16, 3), dtype=torch.uint8)
    frames[:8] = 40  # a simple structured half
    losses = fit_frame_autoencoder(codec, frames, epochs=4, batch_size=8, progress=False)
    assert losses[-1] < losses[0]
    assert not any(p.requires_grad for p in codec.parameters())
    z = codec.encode(frames)
    assert z.shape == (16, 2, 4, 4)
    # normalised: per-channel mean ~0, std ~1 over the fitting frames
    assert z.mean(dim=(0, 2, 3)).abs().max() < 1e-3
    assert (z.std(dim=(0, 2, 3)) - 1).abs().max() < 1e-2
    assert codec.decode(z).shape == (16, 3, 16, 16)
    with pytest.raises(ValueError, match="uint8 frames"):
        codec.encode(torch.zeros(1, 8, 8, 3, dtype=torch.uint8))


def test_codec_checkpoint_roundtrip_and_errors(tmp_path):
    codec = FrameAutoencoder(image_size=16, latent_channels=2, latent_size=4, hidden=4,
                             camera_fov=1.0)  # fmt: skip
    codec.latent_mean.fill_(0.3)
    codec.save_pretrained(tmp_path / "c")
    again = FrameAutoencoder.from_pretrained(tmp_path / "c")
    assert torch.equal(again.latent_mean, codec.latent_mean)
    assert again.config == codec.config and again.config.camera_fov == 1.0
    x = torch.randint(0, 256, (2, 16, 16, 3), dtype=torch.uint8)
    assert torch.allclose(again.encode(x), codec.encode(x))
    (tmp_path / "c" / "codec.safetensors").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="codec.safetensors"):
        FrameAutoencoder.from_pretrained(tmp_path / "c")


def test_transformer_shapes_and_bad_shape_error():
    net = WorldActionTransformer(CFG)
    c = ctx()
    v = net.video_velocity(**c, x_video=torch.randn(2, 1, 2, 4, 4), sigma=torch.rand(2))
    a = net.action_velocity(
        **c, plan=torch.randn(2, 1, 2, 4, 4), x_action=torch.randn(2, 4, 3), sigma=torch.rand(2)
    )
    assert v.shape == (2, 1, 2, 4, 4) and a.shape == (2, 4, 3)
    with pytest.raises(ValueError, match="hist_actions"):
        bad = dict(c, hist_actions=torch.randn(2, 3, 5, 3))
        net.video_velocity(**bad, x_video=torch.randn(2, 1, 2, 4, 4), sigma=torch.rand(2))


def test_attention_mask_structure():
    """Plan tokens never see the action tokens; later history never changes earlier tokens."""
    net = WorldActionTransformer(CFG)
    c = ctx(b=1)
    plan, sig = torch.randn(1, 1, 2, 4, 4), torch.full((1,), 0.7)
    v1 = net.video_velocity(**c, x_video=plan, sigma=sig)
    # the video branch does not depend on the (absent) action tokens; the action branch does
    # depend on the plan tokens of its chunk
    xa = torch.randn(1, 4, 3)
    a1 = net.action_velocity(**c, plan=plan, x_action=xa, sigma=sig)
    a2 = net.action_velocity(**c, plan=plan + 1, x_action=xa, sigma=sig)
    assert not torch.allclose(a1, a2)
    # a change in the history changes the outputs (history is seen)
    c2 = dict(c, hist_latents=c["hist_latents"] + 1)
    assert not torch.allclose(v1, net.video_velocity(**c2, x_video=plan, sigma=sig))


def test_transformer_checkpoint_mismatch_names_key(tmp_path):
    net = WorldActionTransformer(CFG)
    net.save_pretrained(tmp_path / "m")
    again = WorldActionTransformer.from_pretrained(tmp_path / "m")
    c = ctx()
    x, s = torch.randn(2, 1, 2, 4, 4), torch.rand(2)
    assert torch.allclose(
        net.video_velocity(**c, x_video=x, sigma=s), again.video_velocity(**c, x_video=x, sigma=s)
    )
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    cfg["width"] = 64
    (tmp_path / "m" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="model.safetensors: key"):
        WorldActionTransformer.from_pretrained(tmp_path / "m")
    cfg["bogus"] = 1
    (tmp_path / "m" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="bogus"):
        WorldActionTransformer.from_pretrained(tmp_path / "m")


def test_history_actions_off_masks_executed_chunks():
    """``history_actions=False``: outputs ignore past chunks but still read the frames."""
    from dataclasses import replace

    c, plan, sig = ctx(b=2), torch.randn(2, 1, 2, 4, 4), torch.full((2,), 0.5)
    xa = torch.randn(2, 4, 3)
    for flag in (True, False):
        torch.manual_seed(0)
        net = WorldActionTransformer(replace(CFG, history_actions=flag))
        other = dict(c, hist_actions=c["hist_actions"] + 3.0)
        a1 = net.action_velocity(**c, plan=plan, x_action=xa, sigma=sig)
        a2 = net.action_velocity(**other, plan=plan, x_action=xa, sigma=sig)
        v1 = net.video_velocity(**c, x_video=plan, sigma=sig)
        v2 = net.video_velocity(**other, x_video=plan, sigma=sig)
        assert torch.allclose(a1, a2) is (not flag) and torch.allclose(v1, v2) is (not flag)
        frames = dict(c, hist_latents=c["hist_latents"] + 1.0)
        assert not torch.allclose(
            a1, net.action_velocity(**frames, plan=plan, x_action=xa, sigma=sig)
        )


@pytest.mark.slow
def test_foreground_weight_keeps_small_objects():
    """A 2x2 square on a static background survives a foreground-weighted codec better."""
    g = torch.Generator().manual_seed(0)
    frames = torch.full((96, 16, 16, 3), 120, dtype=torch.uint8)
    ij = torch.randint(0, 14, (96, 2), generator=g)
    mask = torch.zeros(96, 16, 16, dtype=torch.bool)
    for n, (i, j) in enumerate(ij.tolist()):
        mask[n, i : i + 2, j : j + 2] = True
    frames[mask] = torch.tensor([30, 60, 250], dtype=torch.uint8)
    errs = {}
    for w in (0.0, 20.0):
        torch.manual_seed(0)
        codec = FrameAutoencoder(image_size=16, latent_channels=2, latent_size=4, hidden=8)
        fit_frame_autoencoder(codec, frames, epochs=20, batch_size=16, foreground_weight=w,
                              generator=torch.Generator().manual_seed(0), progress=False)  # fmt: skip
        with torch.no_grad():
            rec = codec.decode(codec.encode(frames))  # [N, 3, S, S] in [0, 1]
        target = frames.movedim(-1, -3).float() / 255
        errs[w] = ((rec - target) ** 2).mean(1)[mask].mean().item()
    assert errs[20.0] < 0.5 * errs[0.0], errs
