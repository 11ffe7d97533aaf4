"""Smoke training on real ManiSkill frames: FM pretraining lowers its loss; consistency
distillation yields a one-step student whose action error to the teacher falls."""

import pytest
import torch
from test_models_maniskill import H, record_pickcube

from torchrl_wamopd.models import CodecConfig, FrameAutoencoder, WAMConfig, fit_frame_autoencoder
from torchrl_wamopd.modules import WorldActionModel
from torchrl_wamopd.objectives import WAMConsistencyLoss, WAMFlowMatchingLoss
from torchrl_wamopd.transforms import build_history_contexts


@pytest.mark.slow
def test_fm_pretraining_then_consistency_distillation_smoke():
    torch.manual_seed(0)
    data = record_pickcube(num_macro_steps=8)
    codec = FrameAutoencoder(CodecConfig(latent_channels=4, latent_size=8, hidden=8))
    fit_frame_autoencoder(
        codec, torch.cat([data["pixels"], data["next", "pixels"]]), epochs=3, progress=False
    )
    ctx = build_history_contexts(data, history=2, codec=codec)
    a_dim = data["action"].shape[-1]
    cfg = WAMConfig(
        num_blocks=1, width=32, num_heads=2, history=2, chunk=H, action_dim=a_dim,
        latent_channels=4, latent_size=8, proprio_dim=data["proprio"].shape[-1], task_cond_dim=3,
    )  # fmt: skip
    teacher = WorldActionModel(cfg, video_steps=4, action_steps=4)
    acts = ctx["target", "action_chunk"].reshape(-1, a_dim)
    teacher.set_normalization(action_mean=acts.mean(0), action_std=acts.std(0),
                              proprio_mean=ctx["proprio"].mean(0), proprio_std=ctx["proprio"].std(0))  # fmt: skip
    fm = WAMFlowMatchingLoss(teacher, generator=torch.Generator().manual_seed(0))
    fixed = ctx.clone()
    g = torch.Generator().manual_seed(1)
    fixed["fm"] = {
        "sigma_video": torch.rand(8, generator=g), "sigma_action": torch.rand(8, generator=g),
        "noise_video": torch.randn(8, 1, 4, 8, 8, generator=g), "noise_action": torch.randn(8, H, a_dim, generator=g),
    }  # fmt: skip

    def fm_eval():
        with torch.no_grad():
            out = fm(fixed)
            return (out["loss_video_fm"] + out["loss_action_fm"]).item()

    opt = torch.optim.Adam(teacher.parameters(), lr=2e-3)
    before = fm_eval()
    for _ in range(40):
        out = fm(ctx)
        opt.zero_grad()
        (out["loss_video_fm"] + out["loss_action_fm"]).backward()
        opt.step()
    after = fm_eval()
    print(f"FM loss before {before:.4f} after {after:.4f}")
    assert after < 0.8 * before

    # consistency distillation of the 4-step teacher into a one-step student
    teacher.requires_grad_(False)
    # a fresh student (only the normalisation copied), so the one-step gap starts large
    torch.manual_seed(5)
    student = WorldActionModel(cfg, sampler="consistency")
    student.set_normalization(action_mean=teacher.action_mean, action_std=teacher.action_std,
                              proprio_mean=teacher.proprio_mean, proprio_std=teacher.proprio_std)  # fmt: skip
    noise = ctx.select("history", "proprio", "task_cond").clone()
    noise["noise"] = {
        "video": torch.randn(8, 1, 4, 8, 8, generator=g),
        "action": torch.randn(8, H, a_dim, generator=g),
    }
    with torch.no_grad():
        ref = teacher(noise.clone())

    def action_error():
        with torch.no_grad():
            s = student(noise.clone())
            return (
                (
                    (
                        student.normalize_action(s["action_chunk"])
                        - student.normalize_action(ref["action_chunk"])
                    )
                    ** 2
                )
                .mean()
                .item()
            )

    from torchrl.objectives import SoftUpdate

    cd = WAMConsistencyLoss(student, teacher, generator=torch.Generator().manual_seed(2))
    upd = SoftUpdate(cd, eps=0.9)
    opt = torch.optim.Adam(student.parameters(), lr=1e-3)
    err0 = action_error()
    for _ in range(40):
        out = cd(ctx)
        opt.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        opt.step()
        upd.step()
    err1 = action_error()
    print(f"one-step student action error to teacher: before {err0:.4f} after {err1:.4f}")
    assert err1 < err0
