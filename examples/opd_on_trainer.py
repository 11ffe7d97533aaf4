"""OPD with TorchRL's ``Trainer`` hook stages, and a hook of your own registered by ``register_op``.

:class:`~torchrl_wamopd.trainers.OPDTrainer` runs the package's ``default`` recipe
(one package of student collection at the release card's temperature, labelled on write
by the teacher, then epochs of AdamW on rank-8 JointLoRA adapters; ``--rounds N`` makes
it iterative: N rounds of fresh collection, DAgger-mixed with the teacher, over an
aggregated buffer) through the hook stages of ``torchrl.trainers.Trainer``
(``trainer.register_op(stage, hook)``, the same stage names and call signatures).
Anything else you want to happen during training is one more hook. Here it is
``AdapterMonitor``, registered at ``"post_optim_log"`` (called after every optimiser
step with the minibatch it used): it records the adapters' weight norm and the OPD loss
of that minibatch after the update, prints a line, and the script saves the records.

    .venv/bin/python examples/opd_on_trainer.py --out runs/opd_on_trainer
    .venv/bin/python examples/opd_on_trainer.py --contexts 4 --trajectories 2 --rounds 2 \\
        --epochs 1 --batch-size 2 --no-screen --out /tmp/opd_tiny
"""

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import torch

from torchrl_wamopd.modules import lora_parameters
from torchrl_wamopd.releases import Release
from torchrl_wamopd.trainers import OPDConfig, OPDTrainer
from torchrl_wamopd.trainers.config import OPD_RECIPES
from torchrl_wamopd.utils.gc_freeze import freeze_long_lived
from torchrl_wamopd.workflow_config import ITERATIVE_ARM

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--task", default="PushCube-v1")
parser.add_argument("--contexts", type=int, default=None, help="labelled macro-steps per round")
parser.add_argument("--trajectories", type=int, default=None, help="student episodes per round")
parser.add_argument("--epochs", type=int, default=None, help="epochs over the buffer (per round)")
parser.add_argument("--rounds", type=int, default=None,
                    help="iterative OPD with this many collection rounds (default: one package)")  # fmt: skip
parser.add_argument("--batch-size", type=int, default=None)
parser.add_argument("--max-macro-steps", type=int, default=None,
                    help="screening episode length (default: the release's horizon)")  # fmt: skip
parser.add_argument("--no-screen", action="store_true",
                    help="no screening split (and no calibration trajectories): faster, "
                         "the last round is selected")  # fmt: skip
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--out", type=Path, default=Path("runs/opd_on_trainer"))
args = parser.parse_args()
freeze_long_lived()  # ManiSkill's gc.collect() at each scene build then skips the imports
torch.set_num_threads(1)

# -- config: the package's default recipe, shrunk by the flags, at the card's temperature ------
release = Release.load(args.task)
flags = {"contexts": args.contexts, "num_trajectories": args.trajectories, "epochs": args.epochs,
         "rounds": args.rounds, "batch_size": args.batch_size}  # fmt: skip
overrides = {k: v for k, v in flags.items() if v is not None}
if args.rounds is not None:  # rounds of fresh collection, DAgger mixing, aggregated buffer
    overrides = {**ITERATIVE_ARM, **overrides, "mode": "iterative"}
config = OPDConfig.from_dict(
    {**OPD_RECIPES["default"], **overrides, "task": release.task, "seed": args.seed}
)
config = config.resolved(release.noise_scale("student"))  # act_noise_scale=None -> the card's
screening = replace(config.screening, screening_macro_steps=args.max_macro_steps or release.horizon)
if args.no_screen:
    screening = replace(screening, screening_seeds=(), calibration_trajectories=0)
config = replace(config, screening=screening)
print(f"{config.task}: {config.mode} OPD, {config.rounds} rounds x {config.contexts} contexts "
      f"from {config.num_trajectories} trajectories, {config.epochs} epochs at batch "
      f"{config.optim.batch_size}, lr {config.optim.lr:g}, student at noise "
      f"{config.collect.act_noise_scale:g}")  # fmt: skip

# -- build: the trainer, from the release's env factory and its two models ---------------------
# episodes long enough for a collection trajectory and for a screening episode
cap = max(config.macro_steps_per_trajectory, config.screening_episode_steps)
trainer = OPDTrainer.from_env(
    release.env_fn(max_macro_steps=cap),
    release.student,
    release.teacher,
    config,
    out_dir=args.out,
    progress=False,
    screen=not args.no_screen,
)


# -- the hook: yours. Any callable works; this one keeps a reference to the trainer ------------
class AdapterMonitor:
    """After each optimiser step: the LoRA adapters' weight norms and the minibatch's loss.

    TorchRL calls a ``"post_optim_log"`` hook with the minibatch just trained on; the
    loss is recomputed on it (no gradient) after the update, so each record says where
    that step left the adapters. (The trainer logs the loss *before* each update to
    its CSV logger as ``train/loss_total``.)
    """

    def __init__(self, trainer: OPDTrainer):
        self.trainer = trainer
        self.records: list[dict] = []

    def adapter_norm(self, which: str = "lora_") -> float:
        """L2 norm of the adapter tensors whose name contains ``which`` (B starts at 0)."""
        params = [p.detach() for n, p in lora_parameters(self.trainer.student) if which in n]
        return float(torch.linalg.vector_norm(torch.cat([p.reshape(-1) for p in params])))

    def __call__(self, batch):
        with torch.no_grad():
            losses = self.trainer.loss_module(batch.clone())
        terms = {k: float(v) for k, v in losses.items() if k.startswith("loss_")}
        record = {"step": self.trainer.stepper.steps, "round": self.trainer.iteration + 1,
                  "adapter_norm": self.adapter_norm(), "lora_B_norm": self.adapter_norm("lora_B"),
                  "loss": sum(terms.values()), **terms}  # fmt: skip
        self.records.append(record)
        print(f"hook: step {record['step']:3d} round {record['round']} "
              f"adapter_norm={record['adapter_norm']:.6f} lora_B_norm={record['lora_B_norm']:.6f} "
              f"loss={record['loss']:.5f}")  # fmt: skip
        return None  # a dict here would go to the Trainer's own logger


monitor = AdapterMonitor(trainer)
norm_before = monitor.adapter_norm("lora_B")  # 0: the adapters start as the identity
trainer.register_op("post_optim_log", monitor)

# -- train --------------------------------------------------------------------------------------
selection = trainer.train()

# -- report: what the hook recorded, and where the adapters are ---------------------------------
if not monitor.records or not all(math.isfinite(r["loss"]) for r in monitor.records):
    raise FloatingPointError(f"the hook recorded no step or a non-finite loss: {monitor.records}")
first, last = monitor.records[0], monitor.records[-1]
print(f"hook recorded {len(monitor.records)} optimiser steps (trainer: {trainer.stepper.steps}): "
      f"lora_B norm {norm_before:.6f} -> {last['lora_B_norm']:.6f}, "
      f"loss {first['loss']:.5f} -> {last['loss']:.5f}")  # fmt: skip
records_path = args.out / "hook_records.json"
records_path.write_text(json.dumps(monitor.records, indent=1))
print(f"hook records: {records_path}")
picked = selection.get("selected", {}).get("iteration")
print(f"selected round {picked}: {selection.get('reason', 'no selection')}")
print(f"adapters: {args.out / 'selected' / 'adapters.safetensors'} "
      f"(every round's in {trainer.checkpoint_dir})")  # fmt: skip
