"""The one PPO runner (baselines.ppo_runner.PPOTrainer) behind both PPO baselines, on real ManiSkill.

* the resume rule: the same config resumes; another one is refused with a message naming
  the field and the file, before anything in the run folder changes;
* the budget unit: ``total_frames = N`` runs N simulator control steps in both runners.
"""

import hashlib
import json

import pytest
import torch

from torchrl_wamopd.baselines import (
    PPOConfig,
    StudentPPOConfig,
    make_ppo_env,
    make_student_env,
    train_ppo,
    train_student_ppo,
)
from torchrl_wamopd.baselines.ppo_runner import RESUME_FREE, check_resume_config
from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import WorldActionModel

CHUNK = 4
WAM = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=CHUNK, action_dim=8,
                latent_channels=8, latent_size=8, proprio_dim=18, task_cond_dim=3)  # fmt: skip


def _tree(root):
    """Every file under ``root`` with the hash of its bytes."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _state_cfg(**kw) -> PPOConfig:
    base = dict(task="PushCube-v1", total_frames=200, frames_per_batch=100, num_workers=1,
                num_minibatches=2, update_epochs=1, hidden=(16,), eval_every=0,
                eval_episodes=0, checkpoint_every=1, seed=0)  # fmt: skip
    return PPOConfig.from_dict(base | kw)


def _student_cfg(**kw) -> StudentPPOConfig:
    base = dict(task="PushCube-v1", max_macro_steps=3, total_frames=6 * CHUNK,
                frames_per_batch=3 * CHUNK, num_minibatches=1, update_epochs=1, lora_rank=2,
                critic_hidden=(16,), eval_every=0, eval_at_start=False, eval_episodes=0,
                checkpoint_every=1, target_kl=None, reward="dense")  # fmt: skip
    return StudentPPOConfig.from_dict(base | kw)


def _student():
    torch.manual_seed(0)
    return WorldActionModel(WAM, sampler="consistency"), FrameAutoencoder().freeze()


class _Recorder:
    """An env factory that keeps the envs it made (to read their simulator step counters)."""

    def __init__(self, make):
        self.make, self.envs = make, []

    def __call__(self):
        env = self.make()
        self.envs.append(env)
        return env

    def control_steps(self) -> list[int]:
        return [env.base_env.control_steps for env in self.envs]


def test_resume_rule_names_the_field_and_the_file():
    check_resume_config({"lr": 1e-4, "hidden": (16,)}, {"lr": 1e-4, "hidden": [16]}, "f.pt")
    free = {k: 1 for k in RESUME_FREE}
    check_resume_config({"lr": 1e-4, **free}, {"lr": 1e-4, **{k: 2 for k in RESUME_FREE}}, "f.pt")
    with pytest.raises(ValueError, match=r"'run/checkpoint.pt' in \['gamma', 'lr'\]") as err:
        check_resume_config(
            {"lr": 1e-4, "gamma": 0.9}, {"lr": 5e-4, "gamma": 0.8}, "run/checkpoint.pt"
        )
    assert "lr: stored 0.0001, requested 0.0005" in str(err.value)
    with pytest.raises(ValueError, match=r"in \['critic_lr'\].*<absent>"):
        check_resume_config({}, {"critic_lr": 3e-4}, "c.json")


def test_state_ppo_resumes_same_config_and_refuses_another_untouched(tmp_path):
    out = tmp_path / "run"
    first = train_ppo(_state_cfg(total_frames=100), out_dir=out, progress=False)
    assert (first["env_steps"], first["iterations"]) == (100, 1)
    # another config: refused, naming the field and the checkpoint, nothing in the folder changes
    before = _tree(out)
    with pytest.raises(ValueError, match=r"checkpoint\.pt' in \['gamma', 'lr'\]"):
        train_ppo(_state_cfg(lr=1e-3, gamma=0.9), out_dir=out, resume=True, progress=False)
    with pytest.raises(
        ValueError, match=r"in \['hidden'\]: hidden: stored \[16\], requested \[8\]"
    ):
        train_ppo(_state_cfg(hidden=(8,)), out_dir=out, resume=True, progress=False)
    assert _tree(out) == before
    # config.json is checked too (here edited behind the checkpoint's back)
    stored = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps(stored | {"seed": 5}))
    with pytest.raises(ValueError, match=r"config\.json' in \['seed'\]"):
        train_ppo(_state_cfg(), out_dir=out, resume=True, progress=False)
    (out / "config.json").write_text(json.dumps(stored))
    # the same config (a larger budget is allowed) continues from the checkpoint
    second = train_ppo(_state_cfg(total_frames=200), out_dir=out, resume=True, progress=False)
    assert (second["env_steps"], second["iterations"], len(second["history"])) == (200, 2, 1)
    assert json.loads((out / "config.json").read_text())["total_frames"] == 200


def test_state_ppo_total_frames_counts_control_steps(tmp_path):
    cfg = _state_cfg(total_frames=300)
    envs = _Recorder(lambda: make_ppo_env(cfg))
    summary = train_ppo(cfg, out_dir=tmp_path, progress=False, env_fn=envs)
    # envs[0] evaluates (no episodes here), envs[1] is the collector's
    assert envs.control_steps() == [0, 300]
    assert (summary["env_steps"], summary["frames"], summary["iterations"]) == (300, 300, 3)
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert (ckpt["env_steps"], ckpt["budget_unit"]) == (300, "env_steps")
    assert [row["env_steps"] for row in summary["history"]] == [100.0, 200.0, 300.0]


@pytest.mark.slow
def test_student_ppo_total_frames_counts_control_steps(tmp_path):
    student, codec = _student()
    cfg = _student_cfg()  # 24 control steps = 6 macro-steps of H = 4, in batches of 3
    envs = _Recorder(lambda: make_student_env(cfg, codec=codec, model_config=WAM, seed=cfg.seed))
    summary = train_student_ppo(cfg, student=student, codec=codec, out_dir=tmp_path / "a",
                                progress=False, env_fn=envs, budget_unit="env_steps")  # fmt: skip
    assert envs.control_steps() == [0, 6 * CHUNK]
    assert (summary["env_steps"], summary["frames"], summary["iterations"]) == (24, 6, 2)
    ckpt = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    assert (ckpt["env_steps"], ckpt["frames"], ckpt["budget_unit"]) == (24, 6, "env_steps")
    rows = (tmp_path / "a/logs/ppo_student/scalars/train/loss_critic.csv").read_text().split()
    assert [int(r.split(",")[0]) for r in rows] == [12, 24]  # logged at env control steps
    # budgets must be whole macro-steps
    with pytest.raises(ValueError, match=r"total_frames=25 .* multiple of the student's chunk H=4"):
        train_student_ppo(_student_cfg(total_frames=25), student=student, codec=codec,
                          out_dir=tmp_path / "b", budget_unit="env_steps")  # fmt: skip
    assert not (tmp_path / "b" / "config.json").exists()
    # the deprecated default reads the same fields as macro-steps: the same 24 control steps
    envs = _Recorder(lambda: make_student_env(cfg, codec=codec, model_config=WAM, seed=cfg.seed))
    with pytest.warns(DeprecationWarning, match="budget_unit"):
        legacy = train_student_ppo(_student_cfg(total_frames=6, frames_per_batch=3),
                                   student=student, codec=codec, out_dir=tmp_path / "c",
                                   progress=False, env_fn=envs)  # fmt: skip
    assert envs.control_steps() == [0, 6 * CHUNK]
    assert [r["train/loss_critic"] for r in legacy["history"]] == [
        r["train/loss_critic"] for r in summary["history"]
    ]


@pytest.mark.slow
def test_student_ppo_resume_rule(tmp_path):
    student, codec = _student()
    kw = dict(student=student, codec=codec, out_dir=tmp_path, progress=False)
    train_student_ppo(_student_cfg(total_frames=3 * CHUNK), budget_unit="env_steps", **kw)
    before = _tree(tmp_path)
    with pytest.raises(ValueError, match=r"checkpoint\.pt' in \['lora_rank'\]"):
        train_student_ppo(_student_cfg(lora_rank=4), resume=True, budget_unit="env_steps", **kw)
    # the same numbers read in the other unit are another run: refused too
    with pytest.raises(ValueError, match="counted its budgets .* in env_steps"):
        train_student_ppo(_student_cfg(), resume=True, budget_unit="macro_steps", **kw)
    assert _tree(tmp_path) == before
    more = train_student_ppo(_student_cfg(), resume=True, budget_unit="env_steps", **kw)
    assert (more["env_steps"], more["iterations"], len(more["history"])) == (6 * CHUNK, 2, 1)
    # a checkpoint of the former student runner (macro-steps, no unit recorded) resumes as such
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    for key in ("env_steps", "budget_unit"):
        ckpt.pop(key)
    ckpt["config"] = _student_cfg(total_frames=6, frames_per_batch=3).to_dict()
    torch.save(ckpt, tmp_path / "checkpoint.pt")
    (tmp_path / "config.json").write_text(json.dumps(ckpt["config"]))
    with pytest.raises(ValueError, match="counted its budgets .* in macro_steps"):
        train_student_ppo(_student_cfg(total_frames=9, frames_per_batch=3), resume=True,
                          budget_unit="env_steps", **kw)  # fmt: skip
    old = train_student_ppo(_student_cfg(total_frames=9, frames_per_batch=3), resume=True,
                            budget_unit="macro_steps", **kw)  # fmt: skip
    assert (old["frames"], old["env_steps"], old["iterations"]) == (9, 9 * CHUNK, 3)
