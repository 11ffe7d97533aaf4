"""PPO post-training of a WAM student (torchrl_wamopd.baselines.ppo_student), real ManiSkill rgb env."""

import math

import pytest
import torch
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_wamopd.baselines.ppo_student import (
    StudentPPOConfig,
    make_student_env,
    make_student_ppo_modules,
    train_student_ppo,
)
from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import (
    WAMPolicy,
    WorldActionModel,
    apply_joint_lora,
    load_lora_adapters,
)

CFG = WAMConfig(
    num_blocks=1,
    width=32,
    num_heads=2,
    history=2,
    chunk=4,
    action_dim=8,
    latent_channels=8,
    latent_size=8,
    proprio_dim=18,
    task_cond_dim=3,
)


def _student(seed=0):
    torch.manual_seed(seed)
    return WorldActionModel(CFG, sampler="consistency"), FrameAutoencoder().freeze()


def _tiny(**kw):
    base = dict(
        task="PushCube-v1",
        max_macro_steps=3,
        total_frames=12 * CFG.chunk,  # env control steps: 12 macro-steps
        frames_per_batch=6 * CFG.chunk,
        num_minibatches=2,
        update_epochs=2,
        lora_rank=2,
        critic_hidden=(32,),
        eval_every=0,
        eval_at_start=False,
        eval_episodes=1,
        target_kl=None,
        reward="dense",
    )
    base.update(kw)
    return StudentPPOConfig.from_dict(base)


@pytest.mark.slow
def test_gradients_reach_only_lora_log_std_and_critic():
    student, codec = _student()
    cfg = _tiny()
    actor, critic = make_student_ppo_modules(student, config=cfg)
    env = make_student_env(cfg, codec=codec, model_config=CFG, seed=0)
    policy = WAMPolicy(actor, generator=torch.Generator().manual_seed(0), fresh_noise=True)
    with torch.no_grad():
        data = env.rollout(4, policy, break_when_any_done=False)
        data = GAE(gamma=0.9, lmbda=0.95, value_network=critic)(data)
    env.close()
    assert data["action"].shape == (1, 4, CFG.chunk, CFG.action_dim)
    loss = ClipPPOLoss(actor, critic, entropy_bonus=False, functional=False)
    out = loss(data)
    total = out["loss_objective"] + out["loss_critic"]
    assert torch.isfinite(total)
    total.backward()
    named = dict(actor.named_parameters())
    named.update({f"critic.{n}": p for n, p in critic.named_parameters()})
    with_grad = {n for n, p in named.items() if p.grad is not None and p.grad.abs().sum() > 0}
    assert with_grad, "no gradient at all"
    for name in with_grad:
        assert "lora_" in name or name.endswith("log_std") or name.startswith("critic."), name
    assert any("lora_B" in n for n in with_grad)  # fresh adapters: B = 0, so A's grad is 0
    assert any(n.endswith("log_std") for n in with_grad)
    assert any(n.startswith("critic.") for n in with_grad)
    frozen = [
        n
        for n, p in named.items()
        if p.requires_grad
        and not ("lora_" in n or n.endswith("log_std") or n.startswith("critic."))
    ]
    assert frozen == []
    # the caller's student is untouched (deep-copied before JointLoRA)
    assert not any("lora_" in n for n, _ in student.named_parameters())


@pytest.mark.slow
def test_short_post_training_run_changes_only_adapters(tmp_path):
    student, codec = _student()
    base_before = {k: v.clone() for k, v in student.state_dict().items()}
    cfg = _tiny(eval_at_start=True)
    summary = train_student_ppo(
        cfg, student=student, codec=codec, out_dir=tmp_path, progress=False, budget_unit="env_steps"
    )
    assert summary["frames"] == 12 and summary["iterations"] == 2  # macro-steps
    assert summary["env_steps"] == 12 * CFG.chunk
    for row in summary["history"]:
        assert math.isfinite(row["train/loss_objective"]) and math.isfinite(
            row["train/loss_critic"]
        )
    assert 0.0 <= summary["initial_eval"]["success_rate"] <= 1.0
    assert (tmp_path / "lora_adapters.safetensors").is_file()
    assert all(torch.equal(v, student.state_dict()[k]) for k, v in base_before.items())
    # the adapters load into a fresh JointLoRA'd copy of the student and change its output
    fresh = apply_joint_lora(_student()[0], rank=cfg.lora_rank)
    load_lora_adapters(fresh, tmp_path / "lora_adapters.safetensors")
    lora_b = [p for n, p in fresh.named_parameters() if "lora_B" in n]
    assert any(p.abs().sum() > 0 for p in lora_b)
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert ckpt["frames"] == 12 and not torch.equal(
        ckpt["head"]["log_std"], torch.full_like(ckpt["head"]["log_std"], cfg.init_log_std)
    )
    assert ckpt["env_steps"] == 12 * CFG.chunk
    # resume: continue to 18 macro-steps from the checkpoint
    more = train_student_ppo(
        _tiny(total_frames=18 * CFG.chunk),
        student=student,
        codec=codec,
        out_dir=tmp_path,
        resume=True,
        progress=False,
        budget_unit="env_steps",
    )
    assert more["frames"] == 18 and more["iterations"] == 3 and len(more["history"]) == 1


def test_errors_name_the_problem(tmp_path):
    with pytest.raises(TypeError, match="WorldActionModel"):
        make_student_ppo_modules(torch.nn.Linear(2, 2), config=_tiny())
    with pytest.raises(ValueError, match="reward"):
        StudentPPOConfig(reward="shaped")
    student, codec = _student()
    with pytest.raises(ValueError, match="no student-PPO checkpoint"):
        train_student_ppo(
            _tiny(),
            student=student,
            codec=codec,
            out_dir=tmp_path,
            resume=True,
            budget_unit="env_steps",
        )
    with pytest.raises(TypeError, match="WorldActionModel"):
        train_student_ppo(
            _tiny(), student=None, codec=codec, out_dir=tmp_path, budget_unit="env_steps"
        )
    assert not (tmp_path / "config.json").exists()  # refused before anything was written


def _adapter_file(tmp_path, *, rank, alpha=None, seed=1):
    from torchrl_wamopd.modules import lora_parameters, save_lora_adapters

    model = apply_joint_lora(_student()[0], rank=rank, alpha=alpha)
    torch.manual_seed(seed)
    with torch.no_grad():
        for _, p in lora_parameters(model):
            p.normal_()
    path = tmp_path / f"init_r{rank}.safetensors"
    save_lora_adapters(model, path)
    return path, model


def test_init_adapters_start_ppo_from_a_distilled_student(tmp_path):
    """Distill-then-finetune: the PPO adapters start as the file's, exactly."""
    from torchrl_wamopd.baselines.ppo_student import StudentPPOTrainer
    from torchrl_wamopd.modules import lora_parameters

    path, donor = _adapter_file(tmp_path, rank=2)
    student, codec = _student()
    trainer = StudentPPOTrainer(
        _tiny(init_adapters=str(path)), student=student, codec=codec, out_dir=tmp_path / "run"
    )
    try:
        mine, theirs = dict(lora_parameters(trainer.model)), dict(lora_parameters(donor))
        assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    finally:
        trainer.parts.eval_env.close()
    # without init_adapters the adapters start at zero (lora_B), as before
    fresh = StudentPPOTrainer(_tiny(), student=_student()[0], codec=codec, out_dir=tmp_path / "r2")
    try:
        assert all(
            float(p.detach().abs().sum()) == 0
            for n, p in lora_parameters(fresh.model)
            if "lora_B" in n
        )
    finally:
        fresh.parts.eval_env.close()


def test_init_adapters_errors_name_the_file_before_writing(tmp_path):
    student, codec = _student()
    missing = tmp_path / "nope.safetensors"
    with pytest.raises(FileNotFoundError, match="init_adapters.*nope.safetensors"):
        train_student_ppo(_tiny(init_adapters=str(missing)), student=student, codec=codec,
                          out_dir=tmp_path / "a", budget_unit="env_steps")  # fmt: skip
    path, _ = _adapter_file(tmp_path, rank=4)
    with pytest.raises(ValueError, match=r"init_r4.safetensors.*rank 4 / alpha 4.0.*rank 2"):
        train_student_ppo(_tiny(init_adapters=str(path)), student=student, codec=codec,
                          out_dir=tmp_path / "b", budget_unit="env_steps")  # fmt: skip
    assert not (tmp_path / "a" / "config.json").exists()
    assert not (tmp_path / "b" / "config.json").exists()
    with pytest.raises(TypeError, match="init_adapters"):
        StudentPPOConfig(init_adapters=3)
