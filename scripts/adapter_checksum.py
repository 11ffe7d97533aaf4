"""sha256 of the adapters a tiny OPD run selects, to check that a change of the trainer
leaves training bit-identical.

Runs :class:`~torchrl_wamopd.trainers.OPDTrainer` end to end on real ManiSkill with a
tiny random teacher / student pair (the models of ``tests/test_opd_trainer.py``):
collection, labelling, updates, screening, checkpoints and selection. Prints the sha256
of ``selected/adapters.safetensors`` and of every checkpoint's adapters: ``tensors`` hashes
the adapter tensors and metadata in a canonical order (names sorted, with dtype and
shape); ``file`` hashes the file's bytes, which can differ between two processes writing
the same tensors because safetensors writes the metadata keys in an arbitrary order.
Run it on two versions of the package and compare the ``tensors`` lines, e.g.::

    .venv/bin/python scripts/adapter_checksum.py --out /tmp/ck_after
    PYTHONPATH=/path/to/other/checkout .venv/bin/python scripts/adapter_checksum.py \\
        --out /tmp/ck_before

``--mode iterative`` runs two aggregating rounds with DAgger mixing and an adapter
moving average instead of the fixed package's two epochs; ``--resume`` stops after
the first iteration and finishes with a ``resume=True`` trainer; ``--hash RUN`` only
prints the checksums of an existing run folder.
"""

import argparse
import copy
import hashlib
import json
import shutil
import sys
from pathlib import Path

import torch

import torchrl_wamopd
from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import WorldActionModel
from torchrl_wamopd.trainers import OPDConfig, OPDTrainer
from torchrl_wamopd.transforms import make_wam_env

CFG = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=8, action_dim=8,
                latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
TASK = "PushCube-v1"

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", type=Path, help="run folder (replaced)")
parser.add_argument("--hash", type=Path, default=None, help="only hash this run folder")
parser.add_argument("--mode", choices=("fixed_package", "iterative"), default="fixed_package")
parser.add_argument("--resume", action="store_true", help="stop after one iteration, resume")
args = parser.parse_args()
torch.set_num_threads(1)


def sha_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def sha_tensors(path: Path) -> str:
    """sha256 of the metadata (sorted) and every tensor's name, dtype, shape and bytes."""
    from safetensors import safe_open

    h = hashlib.sha256()
    with safe_open(str(path), framework="pt") as f:
        h.update(json.dumps(f.metadata() or {}, sort_keys=True).encode())
        for name in sorted(f.keys()):
            t = f.get_tensor(name).contiguous()
            h.update(f"{name}|{t.dtype}|{list(t.shape)}|".encode())
            h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def report(run: Path) -> None:
    files = sorted((run / "checkpoints").glob("*/adapters.safetensors"))
    for path in [*files, run / "selected" / "adapters.safetensors"]:
        name = path.parent.name
        print(f"{name}: tensors {sha_tensors(path)}  file {sha_file(path)}")


if args.hash is not None:
    report(args.hash)
    sys.exit(0)
if args.out is None:
    parser.error("--out is required (or --hash RUN)")

torch.manual_seed(0)
codec = FrameAutoencoder(hidden=8).freeze()
teacher = WorldActionModel(CFG, sampler="euler", video_steps=2, action_steps=2)
student = WorldActionModel(copy.deepcopy(teacher.network), sampler="consistency")
kw = dict(task=TASK, num_trajectories=1, contexts=2, epochs=2, batch_size=2, lr=1e-3,
          screening_seeds=(900_000,), screening_banks=(0,), disagreement_draws=2,
          calibration_trajectories=1, grad_interaction_every=1)  # fmt: skip
if args.mode == "iterative":
    kw.update(mode="iterative", rounds=2, epochs=1, aggregate=True, ema_decay=0.9)
config = OPDConfig.from_dict(kw)  # flat leaf names read into their sections


def env_fn():
    cap = max(config.macro_steps_per_trajectory, config.screening_episode_steps)
    return make_wam_env(TASK, codec=codec, config=CFG, max_macro_steps=cap)


def trainer(resume: bool = False) -> OPDTrainer:
    return OPDTrainer(copy.deepcopy(student), teacher, env_fn, config=config, out_dir=args.out,
                      progress=False, resume=resume)  # fmt: skip


shutil.rmtree(args.out, ignore_errors=True)
if args.resume:
    trainer().train(max_iterations=1)
    trainer(resume=True).train()
else:
    trainer().train()


print(f"package: {Path(torchrl_wamopd.__file__).parent}")
report(args.out)
