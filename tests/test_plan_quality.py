"""The video-first WAM: residual world-model plans, plan mixing, consistent augmentation,
and the plan diagnostics (plan_quality / plan_reliance) on cases whose answer is known."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_wamopd.evaluation import PlanRecorder, plan_quality, plan_reliance
from torchrl_wamopd.evaluation.plan_quality import plan_metrics
from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import WorldActionModel
from torchrl_wamopd.objectives import WAMConsistencyLoss, WAMFlowMatchingLoss
from torchrl_wamopd.trainers.release import augmented_contexts
from torchrl_wamopd.transforms import make_wam_env

TINY = dict(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
            latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)  # fmt: skip


def _ctx(n=6, seed=0, cfg=None):
    cfg = cfg or WAMConfig(**TINY)
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            ("history", "latents"): torch.randn(n, cfg.history, *cfg.latent_shape, generator=g),
            ("history", "actions"): torch.randn(n, cfg.history, cfg.chunk, cfg.action_dim, generator=g),
            ("history", "mask"): torch.ones(n, cfg.history, dtype=torch.bool),
            "proprio": torch.randn(n, cfg.proprio_dim, generator=g),
            "task_cond": torch.randn(n, cfg.task_cond_dim, generator=g),
            ("target", "video_plan"): torch.randn(n, 1, *cfg.latent_shape, generator=g),
            ("target", "action_chunk"): torch.randn(n, cfg.chunk, cfg.action_dim, generator=g),
        },
        [n],
    )  # fmt: skip


@pytest.mark.parametrize("sampler,steps", [("euler", 10), ("euler", 3), ("consistency", 1)])
def test_residual_plan_with_a_zero_video_head_is_the_latest_latent(sampler, steps):
    model = WorldActionModel(WAMConfig(**TINY, plan_residual=True), sampler=sampler,
                             video_steps=steps)  # fmt: skip
    model.set_normalization(plan_delta_std=torch.tensor([0.3, 2.0]))
    td = _ctx()
    out = model.plan_video(td.clone(), noise=torch.randn(6, 1, 2, 4, 4))
    latest = td["history", "latents"][:, -1:]
    # the head starts at zero: the untrained world model is exactly the copy baseline
    torch.testing.assert_close(out["video_plan"], latest)
    # and a head that does predict moves the plan by delta_std * its output
    with torch.no_grad():
        model.network.video_head[1].bias.fill_(1.0)
    moved = model.plan_video(td.clone(), noise=torch.randn(6, 1, 2, 4, 4))["video_plan"]
    torch.testing.assert_close(moved - latest, torch.tensor([0.3, 2.0]).view(1, 1, 2, 1, 1)
                               .expand_as(moved))  # fmt: skip


def test_flow_space_round_trip_and_velocity_model_is_identity():
    res = WorldActionModel(WAMConfig(**TINY, plan_residual=True))
    res.set_normalization(plan_delta_std=torch.tensor([0.5, 4.0]))
    td = _ctx()
    z = td["target", "video_plan"]
    r = res.to_flow(td, z)
    torch.testing.assert_close(res.from_flow(td, r), z)
    assert not torch.allclose(r, z)
    vel = WorldActionModel(WAMConfig(**TINY))
    assert vel.to_flow(td, z) is z
    with pytest.raises(ValueError, match="plan_residual"):
        vel.set_normalization(plan_delta_std=torch.ones(2))


def test_residual_flow_matching_regresses_the_clean_change():
    model = WorldActionModel(WAMConfig(**TINY, plan_residual=True))
    td = _ctx()
    n = td.shape[0]
    td.set(("fm", "sigma_video"), torch.full((n,), 0.7))
    td.set(("fm", "noise_video"), torch.randn(n, 1, 2, 4, 4))
    out = WAMFlowMatchingLoss(model)(td)
    # zero head: x0_hat = 0, so the loss is the mean squared normalised change
    change = td["target", "video_plan"] - td["history", "latents"][:, -1:]
    torch.testing.assert_close(out["video_fm_mse"], (change**2).mean())


def test_plan_mix_conditions_the_action_on_the_models_own_plan():
    torch.manual_seed(0)
    model = WorldActionModel(WAMConfig(**TINY, plan_residual=True))
    with torch.no_grad():
        model.network.video_head[1].bias.fill_(3.0)  # own plan far from the real one
    td = _ctx()
    n = td.shape[0]
    fixed = {("fm", "sigma_video"): torch.full((n,), 0.5), ("fm", "sigma_action"): torch.full((n,), 0.5),
             ("fm", "noise_video"): torch.randn(n, 1, 2, 4, 4),
             ("fm", "noise_action"): torch.randn(n, 2, 3)}  # fmt: skip
    for k, v in fixed.items():
        td.set(k, v)
    forced = WAMFlowMatchingLoss(model)(td)["action_fm_mse"]
    td.set(("fm", "plan_draw"), torch.ones(n))  # draws >= p: real plan for every context
    same = WAMFlowMatchingLoss(model, plan_mix=0.5)(td)["action_fm_mse"]
    torch.testing.assert_close(same, forced)
    td.set(("fm", "plan_draw"), torch.zeros(n))  # draws < p: the model's own plan
    mixed = WAMFlowMatchingLoss(model, plan_mix=0.5)(td)["action_fm_mse"]
    assert not torch.allclose(mixed, forced)
    with pytest.raises(ValueError, match="plan_mix"):
        WAMFlowMatchingLoss(model, plan_mix=1.5)


def test_consistency_distillation_of_a_residual_teacher_trains():
    teacher = WorldActionModel(WAMConfig(**TINY, plan_residual=True), sampler="euler")
    teacher.set_normalization(plan_delta_std=torch.tensor([0.5, 2.0]))
    student = WorldActionModel(WAMConfig(**TINY, plan_residual=True), sampler="consistency")
    student.load_state_dict(teacher.state_dict())
    loss = WAMConsistencyLoss(student, teacher, generator=torch.Generator().manual_seed(0))
    out = loss(_ctx())
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    assert torch.isfinite(total)
    total.backward()
    assert student.network.video_head[1].weight.grad.abs().sum() > 0
    other = WorldActionModel(WAMConfig(**TINY, plan_residual=True), sampler="consistency")
    with pytest.raises(ValueError, match="plan_delta_std"):
        WAMConsistencyLoss(other, teacher)


def test_episode_shift_moves_current_and_next_frames_together():
    # a 3-step episode whose next frame is the following step's frame
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 255, (4, 16, 16, 3), dtype=torch.uint8, generator=g)
    demos = TensorDict({"pixels": frames[:3], ("next", "pixels"): frames[1:],
                        "action": torch.zeros(3, 2, 8), "episode": torch.zeros(3, dtype=torch.long),
                        "macro_step": torch.arange(3), "proprio": torch.zeros(3, 18),
                        "task_cond": torch.zeros(3, 3)}, [3])  # fmt: skip
    codec = FrameAutoencoder(image_size=16, latent_channels=2, latent_size=4, hidden=4)
    for mode, consistent in (("episode", True), ("frame", False)):
        ctx = augmented_contexts(demos, codec, history=2, copies=2, max_shift=3, seed=1,
                                 shift_mode=mode)[3:]  # the augmented copy  # fmt: skip
        nxt, cur = ctx["target", "video_plan"][:2, 0], ctx["history", "latents"][1:, -1]
        assert torch.allclose(nxt, cur, atol=1e-6) is consistent, mode


def test_plan_metrics_known_answers():
    real, copy = torch.randn(5, 2, 4, 4), torch.randn(5, 2, 4, 4)
    assert plan_metrics(real[:, None], copy, real)["ratio"] == 0.0
    assert plan_metrics(copy[:, None], copy, real)["ratio"] == 1.0
    with pytest.raises(ValueError, match="plans"):
        plan_metrics(real, copy, real)


def test_plan_reliance_is_one_for_a_model_that_ignores_its_plan():
    model = WorldActionModel(WAMConfig(**TINY))
    original = model.network.action_velocity

    def reader(**kw):  # a decoder whose velocity moves with the plan's mean
        return original(**kw) + 50 * kw["plan"].mean(dim=(1, 2, 3, 4)).view(-1, 1, 1)

    model.network.action_velocity = reader
    reads = plan_reliance(model, _ctx(n=8))
    assert reads["reliance"] > 2.0 and reads["other_plan_ratio"] > 2.0

    def blind(**kw):
        return original(**{**kw, "plan": torch.zeros_like(kw["plan"])})

    model.network.action_velocity = blind
    r = plan_reliance(model, _ctx(n=8))
    assert r["other_plan_change"] == 0.0 and r["real_future_change"] == 0.0
    assert r["reliance"] == pytest.approx(1.0)
    with pytest.raises(KeyError, match="future"):
        plan_reliance(model, _ctx().exclude(("target", "video_plan")))


def test_plan_recorder_needs_its_keys():
    rec = PlanRecorder("m")
    with pytest.raises(KeyError, match="video_plan"):
        rec(task="T", seed=0, bank=0, policy="m", macro_step=0, td=TensorDict({}, [1]))
    with pytest.raises(ValueError, match="saw no step"):
        rec.tensors()


@pytest.mark.slow
def test_plan_quality_closed_loop_copy_model_has_ratio_one():
    """On the real simulator: an untrained residual WAM plans the latest frame (ratio 1)."""
    cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                    latent_channels=8, latent_size=8, proprio_dim=18, plan_residual=True)  # fmt: skip
    model = WorldActionModel(cfg, sampler="consistency")
    codec = FrameAutoencoder()

    def env_fn():
        return make_wam_env("PushCube-v1", codec=codec, config=cfg, max_macro_steps=2)

    out = plan_quality(model, codec, env_fn, seeds=[900_100], max_macro_steps=2)
    assert out["contexts"] == 2 and out["ratio"] == pytest.approx(1.0)
    assert out["copy_mse"] > 0 and "reencode_plan" in out


def test_action_proprio_dropout_hides_proprio_from_the_action_branch_only():
    torch.manual_seed(0)
    model = WorldActionModel(WAMConfig(**TINY, plan_residual=True))
    td = _ctx()
    n = td.shape[0]
    for k, v in {("fm", "sigma_video"): torch.full((n,), 0.5),
                 ("fm", "sigma_action"): torch.full((n,), 0.5),
                 ("fm", "noise_video"): torch.randn(n, 1, 2, 4, 4),
                 ("fm", "noise_action"): torch.randn(n, 2, 3)}.items():  # fmt: skip
        td.set(k, v)
    other = td.clone()
    other.set("proprio", torch.randn(n, 4))
    loss = WAMFlowMatchingLoss(model, action_proprio_dropout=0.5)
    for t in (td, other):
        t.set(("fm", "proprio_draw"), torch.zeros(n))  # every context hides its proprio
    hidden = [loss(t)["action_fm_mse"] for t in (td, other)]
    torch.testing.assert_close(hidden[0], hidden[1])
    for t in (td, other):
        t.set(("fm", "proprio_draw"), torch.ones(n))  # none does
    seen = [loss(t)["action_fm_mse"] for t in (td, other)]
    assert not torch.allclose(seen[0], seen[1])
