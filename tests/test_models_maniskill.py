"""The codec and the WAM on real ManiSkill frames (PickCube, CPU rendering, gym directly)."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_wamopd.models import CodecConfig, FrameAutoencoder, WAMConfig, fit_frame_autoencoder
from torchrl_wamopd.modules import WAMPolicy, WorldActionModel
from torchrl_wamopd.transforms import build_history_contexts

H = 4


def record_pickcube(num_macro_steps=6, seed=0):
    """Random-policy macro-steps in the demo-buffer layout, rendered once per chunk."""
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("mani_skill")
    import mani_skill.envs  # noqa: F401

    try:
        env = gym.make(
            "PickCube-v1", obs_mode="rgb", render_backend="cpu",
            sensor_configs=dict(width=64, height=64), control_mode="pd_joint_delta_pos",
        )  # fmt: skip
    except Exception as err:  # no Vulkan device / assets on this machine
        pytest.skip(f"ManiSkill unavailable: {err}")
    obs, _ = env.reset(seed=seed)
    g = torch.Generator().manual_seed(seed)
    rows = []
    for t in range(num_macro_steps):
        pix = obs["sensor_data"]["base_camera"]["rgb"][0].clone()
        qpos, qvel = obs["agent"]["qpos"][0], obs["agent"]["qvel"][0]
        chunk = torch.rand(H, env.action_space.shape[-1], generator=g) * 2 - 1
        for a in chunk:
            obs, *_ = env.step(a[None])
        rows.append(
            {
                "pixels": pix,
                "proprio": torch.cat([qpos, qvel]).float(),
                "task_cond": torch.zeros(3),
                "action": chunk,
                "episode": torch.tensor(0),
                "macro_step": torch.tensor(t),
                "next": {"pixels": obs["sensor_data"]["base_camera"]["rgb"][0].clone()},
            }
        )
    env.close()
    return TensorDict.maybe_dense_stack([TensorDict(r, []) for r in rows])


@pytest.mark.slow
def test_codec_and_wam_on_real_maniskill_frames():
    torch.manual_seed(0)
    data = record_pickcube()
    assert data["pixels"].shape == (6, 64, 64, 3) and data["pixels"].dtype == torch.uint8
    codec = FrameAutoencoder(CodecConfig(latent_channels=4, latent_size=8, hidden=8))
    frames = torch.cat([data["pixels"], data["next", "pixels"]])
    losses = fit_frame_autoencoder(codec, frames, epochs=3, batch_size=12, progress=False)
    assert losses[-1] < losses[0]
    ctx = build_history_contexts(data, history=2, codec=codec)
    a_dim = data["action"].shape[-1]
    cfg = WAMConfig(
        num_blocks=1, width=32, num_heads=2, history=2, chunk=H, action_dim=a_dim,
        latent_channels=4, latent_size=8, proprio_dim=data["proprio"].shape[-1], task_cond_dim=3,
    )  # fmt: skip
    policy = WAMPolicy(WorldActionModel(cfg, sampler="euler", video_steps=2, action_steps=2))
    out = policy(ctx.clone())
    assert out["action"].shape == (6, H, a_dim) and torch.isfinite(out["action"]).all()
    assert out["video_plan"].shape == (6, 1, 4, 8, 8)
    assert codec.decode(out["video_plan"][:, 0]).shape == (6, 3, 64, 64)
