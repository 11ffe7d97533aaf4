"""Fixed-package WAM-OPD in plain Python: collect once, label on write, 3 epochs of LoRA updates.

The paper's recipe without a trainer class (``OPDTrainer`` is the same algorithm with
checkpoints and screening): the released one-step student rolls out ``--trajectories``
episodes (``--contexts`` macro-steps in all) with a TorchRL ``Collector``; the frozen
many-step teacher labels every visited history as it is written into the replay buffer;
``OPDLoss`` (paper eq. objective) trains rank-8 JointLoRA adapters with AdamW.

    .venv/bin/python examples/custom_opd_loop.py --released path/to/release   # a `wamopd release` folder
    .venv/bin/python examples/custom_opd_loop.py --random-init --contexts 16 --trajectories 2
"""

import argparse
import math
from pathlib import Path

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement

from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import (
    LockedNoiseBank,
    WAMPolicy,
    WorldActionModel,
    apply_joint_lora,
    lora_parameters,
    save_lora_adapters,
)
from torchrl_wamopd.objectives import OPDLoss
from torchrl_wamopd.releases import Release
from torchrl_wamopd.transforms.teacher_labeler import TeacherLabeler
from torchrl_wamopd.utils.gc_freeze import freeze_long_lived

# Entries of a collected step that OPD reads; pixels and the "next" sub-TensorDict are dropped.
CONTEXT_KEYS = [("history", "latents"), ("history", "actions"), ("history", "mask"), "proprio",
                "task_cond", "video_plan", "action_chunk", ("noise", "video"), ("noise", "action"),
                "scene_seed", "macro_step"]  # fmt: skip

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--task", default="PushCube-v1")
parser.add_argument("--released", type=Path, default=None, help="a release folder (card.json)")
parser.add_argument("--random-init", action="store_true", help="tiny random teacher/student")
parser.add_argument("--contexts", type=int, default=160, help="labelled macro-steps in the package")
parser.add_argument("--trajectories", type=int, default=8)
parser.add_argument("--epochs", type=int, default=3)
parser.add_argument("--batch-size", type=int, default=4)
parser.add_argument("--lr", type=float, default=2e-5)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--out", type=Path, default=Path("runs/custom_opd"))
args = parser.parse_args()
freeze_long_lived()  # ManiSkill's gc.collect() at each scene build then skips the imports
torch.manual_seed(args.seed)  # the buffer's sampler draws its permutations from the global RNG

# -- build: models, env factory, labeller, buffer, loss, optimiser ----------------------------
release = None
if not args.random_init:
    try:  # a given release folder, else the one shipped in torchrl_wamopd/released/<task>
        release = Release.load(args.task, path=args.released)
    except FileNotFoundError as err:
        if args.released is not None:
            raise
        print(f"{err}\n-> falling back to --random-init")
if release is None:  # a tiny random pair (the student is the teacher's one-step map)
    cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=8, patch_size=4)
    codec = FrameAutoencoder(image_size=64, latent_channels=8, latent_size=8, hidden=8).eval()
    teacher = WorldActionModel(cfg, sampler="euler", video_steps=10, action_steps=10)
    teacher.set_normalization(action_std=torch.full((cfg.action_dim,), 0.05))  # small moves
    student = WorldActionModel(cfg, sampler="consistency", video_steps=1, action_steps=1)
    student.load_state_dict(teacher.state_dict())
    release = Release(student=student, teacher=teacher, codec=codec, task=args.task)
teacher = release.teacher
student = apply_joint_lora(release.student, rank=8, alpha=16)  # as OPDConfig; base frozen
steps_per_traj = args.contexts // args.trajectories
# the task's WAM env: episodes of steps_per_traj macro-steps, scene seeds drawn from args.seed
env_fn = release.env_fn(max_macro_steps=steps_per_traj, seed=args.seed)

labeler = TeacherLabeler(teacher, noise_bank=LockedNoiseBank(args.task, "teacher"), batch_size=32)
rb = TensorDictReplayBuffer(
    storage=LazyTensorStorage(args.contexts),
    sampler=SamplerWithoutReplacement(drop_last=True),
    batch_size=args.batch_size,
)
rb.append_transform(labeler, invert=True)  # label on write: the teacher runs once per context
loss_fn = OPDLoss(student, video_coeff=1.0, action_coeff=1.0, flow_coeff=0.2)
params = [p for _, p in lora_parameters(student)]
optim = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.0)

# -- collect the package with the student's deployment policy --------------------------------
# fresh_noise: a collector carries the last step's noise into the next step; draw new
# student noise for every macro-step instead of reusing it.
student_policy = WAMPolicy(
    student, generator=torch.Generator().manual_seed(args.seed + 1), fresh_noise=True
)

# Scene seeds come from the env's own generator (env_fn's seed=); no collector.set_seed,
# which would reseed that generator after the first reset and repeat the first scene.
collector = Collector(env_fn, student_policy, frames_per_batch=args.contexts,
                      total_frames=args.contexts, max_frames_per_traj=steps_per_traj,
                      auto_register_policy_transforms=False)  # fmt: skip
batch = next(iter(collector)).reshape(-1)
collector.shutdown()
n_episodes = batch["collector", "traj_ids"].unique().numel()
n_scenes = batch["scene_seed"].unique().numel()
success = batch["next", "info", "success"].float().mean()
contexts = batch.select(*CONTEXT_KEYS).clone()
# eps_a of the flow term, stored with each context so every epoch (and a rerun) reuses it
flow_gen = torch.Generator().manual_seed(args.seed + 2)
contexts["noise", "flow"] = torch.randn(contexts.shape[0], *student_policy.noise_shapes[("noise", "action")],
                                        generator=flow_gen)  # fmt: skip
rb.extend(contexts)  # TeacherLabeler writes ("teacher", "video_plan"/"action_chunk") here
print(
    f"collected {len(rb)} contexts: {n_episodes} episodes, {n_scenes} scenes, "
    f"success at {success:.0%} of macro-steps"
)

# -- train: epochs x (contexts / batch) AdamW steps on the LoRA parameters -------------------
steps_per_epoch = len(rb) // args.batch_size
for epoch in range(args.epochs):
    for step in range(steps_per_epoch):
        losses = loss_fn(rb.sample())
        total = sum(v for k, v in losses.items() if k.startswith("loss_"))
        if not math.isfinite(total.item()):
            raise FloatingPointError(f"non-finite OPD loss at epoch {epoch + 1} step {step + 1}")
        optim.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)  # as OPDConfig.grad_clip
        optim.step()
        print(f"epoch {epoch + 1} step {step + 1:3d}/{steps_per_epoch} loss_total={total.item():.5f} "
              + " ".join(f"{k}={losses[k].item():.5f}" for k in ("loss_video", "loss_action", "loss_flow")))  # fmt: skip

path = save_lora_adapters(student, args.out / "adapters.safetensors")
print(f"saved {len(params)} adapter tensors to {path}")
