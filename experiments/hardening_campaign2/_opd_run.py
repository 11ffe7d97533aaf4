"""A tiny two-round OPD run on the real simulator, killed (KeyboardInterrupt) inside round 2.

The interrupt is raised from the optimiser's second step (the first step of round 2, after
round 1's checkpoint), the way Ctrl-C or a dying worker ends a run part-way through.
"""

from __future__ import annotations

import copy
from unittest import mock

import torch
from _harness import Outcome, tmp

TASK = "PushCube-v1"


def _models():
    from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
    from torchrl_wamopd.modules import WorldActionModel

    torch.manual_seed(0)
    cfg = WAMConfig(num_blocks=1, width=16, num_heads=2, history=2, chunk=8, action_dim=8,
                    latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
    codec = FrameAutoencoder(hidden=4).freeze()
    teacher = WorldActionModel(cfg, sampler="euler", video_steps=1, action_steps=1)
    student = WorldActionModel(copy.deepcopy(teacher.network), sampler="consistency")
    return cfg, codec, teacher, student


def _trainer(models, out, resume=False):
    from torchrl_wamopd.trainers import OPDConfig, OPDTrainer
    from torchrl_wamopd.transforms import make_wam_env

    cfg, codec, teacher, student = models
    opd = OPDConfig(task=TASK, mode="iterative", rounds=2, num_trajectories=1, contexts=1,
                    epochs=1, batch_size=1, lr=1e-3, screening_seeds=(),
                    calibration_trajectories=0, grad_interaction_every=0)  # fmt: skip

    def env_fn():
        return make_wam_env(TASK, codec=codec, config=cfg, max_macro_steps=1)

    return OPDTrainer(copy.deepcopy(student), teacher, env_fn, config=opd, out_dir=out,
                      progress=False, resume=resume)  # fmt: skip


def interrupted_equals_uninterrupted():
    from torchrl_wamopd.modules import lora_state_dict

    models = _models()
    full = _trainer(models, tmp() / "full")
    full.train()
    part_dir = tmp() / "part"
    part = _trainer(models, part_dir)
    real_step = torch.optim.AdamW.step
    calls = {"n": 0}

    def step(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt("killed inside round 2")
        return real_step(self, *a, **k)

    try:
        with mock.patch.object(torch.optim.AdamW, "step", step):
            part.train()
    except KeyboardInterrupt:
        pass
    else:
        return Outcome("unclear", "the injected interrupt never fired")
    resumed = _trainer(models, part_dir, resume=True)
    resumed.train()
    a, b = lora_state_dict(full.student), lora_state_dict(resumed.student)
    same = bool(a) and a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    return "resumed" if same else Outcome("data_loss", "resumed adapters differ from the full run")
