"""The release pipeline: demos -> frame codec -> teacher -> one-step student -> model card.

This mirrors how the paper's starting point came about (LingBot-VA teacher, Flash-WAM
student distilled from it) at a scale a 2-core CPU can run:

1. motion-planner demonstrations replayed through ``ManiSkillEnv`` (rgb, macro-steps
   of ``H`` relative joint targets),
2. a frozen conv frame codec fitted on the demo frames,
3. the teacher: a flow-matching WAM (:class:`~torchrl_wamopd.objectives.WAMFlowMatchingLoss`)
   on history contexts built from the demos, with +-``pixel_shift`` px random-shift
   augmentation precomputed in latent space,
4. the released student: a copy of the teacher switched to the one-step consistency
   parameterisation and distilled with :class:`~torchrl_wamopd.objectives.WAMConsistencyLoss`
   for a fixed, documented budget (``student_steps``),
5. screening evaluation of both and a model card (JSON + Markdown).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import platform
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import SoftUpdate

from torchrl_wamopd.evaluation.plan_quality import (
    PlanRecorder,
    plan_quality,
    recorded_diagnostics,
)
from torchrl_wamopd.models import CodecConfig, FrameAutoencoder, WAMConfig, fit_frame_autoencoder
from torchrl_wamopd.modules import WAMPolicy, WorldActionModel
from torchrl_wamopd.objectives import WAMConsistencyLoss, WAMFlowMatchingLoss
from torchrl_wamopd.trainers.config import JsonConfig
from torchrl_wamopd.transforms.history import build_history_contexts
from torchrl_wamopd.transforms.wam_env import make_wam_env
from torchrl_wamopd.utils.checks import (
    DEMO_SEEDS,
    SCREENING_SEEDS,
    check_float,
    check_int,
    check_seed,
    check_seeds,
)
from torchrl_wamopd.utils.io import atomic_write_json, atomic_write_text, read_json

__all__ = [
    "ReleaseConfig",
    "augmented_contexts",
    "demo_contexts",
    "distill_student",
    "fit_teacher",
    "load_demo_data",
    "load_released",
    "release",
    "released_dir",
    "screen_models",
    "train_codec",
    "train_student",
    "train_teacher",
]

CARD_SCHEMA = "torchrl_wamopd.model_card/v1"
#: Where released checkpoints live inside the package (``torchrl_wamopd/released/<task>``).
RELEASED_ROOT = Path(__file__).resolve().parent.parent / "released"


@dataclass
class ReleaseConfig(JsonConfig):
    """Everything that determines a release (the model card stores it verbatim).

    Examples:
        >>> cfg = ReleaseConfig(task="PushCube-v1")
        >>> cfg.model_config().chunk, cfg.codec_config().latent_shape
        (8, (8, 8, 8))
        >>> ReleaseConfig.from_dict(cfg.to_dict()) == cfg
        True
    """

    task: str = "PushCube-v1"
    num_demos: int = 150
    demo_seed: int = 0
    # control-step limit of a motion-planner demo (longer plans count as failures);
    # DrawSVG-v1's plans run 460-500 steps
    demo_max_steps: int = 400
    action_chunk: int = 8
    image_size: int = 64
    camera_fov: float | None = None  # None: the task's camera; see ManiSkillEnv(camera_fov)
    # codec
    latent_channels: int = 8
    latent_size: int = 8
    codec_hidden: int = 16
    codec_epochs: int = 40
    codec_foreground_weight: float = 20.0  # small objects survive the codec
    # model (sized for a 2-core CPU: ~0.3 s per teacher step at batch 32)
    history: int = 2
    num_blocks: int = 3
    width: int = 64
    num_heads: int = 4
    patch_size: int = 4
    history_actions: bool = False  # see WAMConfig.history_actions (copycat)
    # video branch as a residual world model (see WAMConfig.plan_residual)
    plan_residual: bool = True
    # teacher (flow matching)
    pixel_shift: int = 4
    # "episode": one random shift per episode and augmented copy, shared by every frame
    # of it (current, history and next frame move together, so the next-frame target
    # is a prediction, not noise); "frame": each frame shifted independently (before 0.2)
    shift_mode: str = "episode"
    # probability that a teacher training context's action branch reads the model's own
    # detached plan estimate instead of the real next latent (WAMFlowMatchingLoss.plan_mix)
    plan_mix: float = 0.5
    # probability that a teacher training context's action branch runs without its
    # proprio token (WAMFlowMatchingLoss.action_proprio_dropout): the chunk must then be
    # decoded from the frames and the plan, so the action learns to read the plan
    action_proprio_dropout: float = 0.0
    # Gaussian noise on the teacher's training proprio, in units of each dim's std
    # (0: off). Against a proprio shortcut: joint velocities foretell the next chunk.
    proprio_noise: float = 0.0
    # Probability that a training context's proprio is replaced by the data mean
    # (modality dropout: the teacher must then find the object in its frames).
    proprio_dropout: float = 0.0
    # Sampling weight of first-macro-step contexts relative to the others (1: uniform).
    # The first chunk is the only one whose direction the frames alone must supply.
    first_chunk_weight: float = 1.0
    augment_copies: int = 4
    teacher_steps: int = 10000
    teacher_batch_size: int = 32
    teacher_lr: float = 3e-4
    teacher_video_steps: int = 10
    teacher_action_steps: int = 10
    # student (consistency distillation, fixed budget)
    student_steps: int = 200
    student_batch_size: int = 32
    student_lr: float = 1e-4
    # screening
    screening_seeds: tuple[int, ...] = field(default_factory=lambda: tuple(range(900_000, 900_010)))
    screening_banks: tuple[int, ...] = (0,)
    max_macro_steps: int = 20
    seed: int = 0

    def __post_init__(self):
        if not 0.0 <= self.proprio_dropout <= 1.0:
            raise ValueError(
                f"ReleaseConfig.proprio_dropout={self.proprio_dropout} is not in [0, 1]"
            )
        if self.proprio_noise < 0:
            raise ValueError(f"ReleaseConfig.proprio_noise={self.proprio_noise} is negative")
        if self.camera_fov is not None and not 0.0 < float(self.camera_fov) < math.pi:
            raise ValueError(
                f"ReleaseConfig.camera_fov={self.camera_fov} is not in (0, pi) radians"
            )
        if self.shift_mode not in ("episode", "frame"):
            raise ValueError(
                f"ReleaseConfig.shift_mode={self.shift_mode!r} is not 'episode' or 'frame'"
            )
        for name in ("plan_mix", "action_proprio_dropout"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"ReleaseConfig.{name}={getattr(self, name)} is not in [0, 1]")
        if self.demo_max_steps < 1:
            raise ValueError(f"ReleaseConfig.demo_max_steps={self.demo_max_steps} is not positive")
        if not self.first_chunk_weight > 0:
            raise ValueError(
                f"ReleaseConfig.first_chunk_weight={self.first_chunk_weight} is not positive"
            )
        n = "ReleaseConfig"
        for name in ("num_demos", "action_chunk", "image_size", "latent_channels",
                     "latent_size", "codec_hidden", "codec_epochs", "history", "num_blocks",
                     "width", "num_heads", "patch_size", "augment_copies",
                     "teacher_batch_size", "teacher_video_steps", "teacher_action_steps",
                     "student_batch_size", "max_macro_steps"):  # fmt: skip
            setattr(self, name, check_int(getattr(self, name), f"{n}.{name}", low=1))
        for name in ("pixel_shift", "teacher_steps", "student_steps"):
            setattr(self, name, check_int(getattr(self, name), f"{n}.{name}", low=0))
        for name in ("teacher_lr", "student_lr"):
            value = check_float(getattr(self, name), f"{n}.{name}")
            if not value > 0:
                raise ValueError(f"{n}.{name} must be > 0, got {value}")
            setattr(self, name, value)
        self.seed = check_seed(self.seed, f"{n}.seed")
        # demos use scene seeds demo_seed, demo_seed + 1, ...: all inside the demo split
        self.demo_seed = check_seed(self.demo_seed, f"{n}.demo_seed")
        if self.demo_seed + self.num_demos * 2 > DEMO_SEEDS.stop:
            raise ValueError(
                f"{n}.demo_seed={self.demo_seed} with num_demos={self.num_demos} can reach past "
                f"the demo split [0, {DEMO_SEEDS.stop}) (screening seeds start there)"
            )
        self.screening_seeds = check_seeds(
            self.screening_seeds, f"{n}.screening_seeds", split=SCREENING_SEEDS
        )
        if not self.screening_seeds:
            raise ValueError(f"{n}.screening_seeds is empty: the release rule needs them")
        self.screening_banks = tuple(
            check_int(b, f"{n}.screening_banks[{i}]", low=0)
            for i, b in enumerate(self.screening_banks)
        )

    def codec_config(self) -> CodecConfig:
        """The frame codec's config."""
        return CodecConfig(
            image_size=self.image_size,
            camera_fov=self.camera_fov,
            latent_channels=self.latent_channels,
            latent_size=self.latent_size,
            hidden=self.codec_hidden,
        )

    def model_config(
        self, *, action_dim: int = 8, proprio_dim: int = 18, task_cond_dim: int = 3
    ) -> WAMConfig:
        """The WAM's config (dims of the task's env)."""
        return WAMConfig(
            num_blocks=self.num_blocks,
            width=self.width,
            num_heads=self.num_heads,
            patch_size=self.patch_size,
            history=self.history,
            chunk=self.action_chunk,
            action_dim=action_dim,
            latent_channels=self.latent_channels,
            latent_size=self.latent_size,
            proprio_dim=proprio_dim,
            task_cond_dim=task_cond_dim,
            history_actions=self.history_actions,
            plan_residual=self.plan_residual,
        )


# ---------------------------------------------------------------------- data
def _random_shift(
    frames: torch.Tensor,
    max_shift: int,
    gen: torch.Generator | None = None,
    *,
    offsets: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """DrQ-style random shift of uint8 ``[N, S, S, 3]`` frames (replicate padding).

    ``offsets``: per-frame ``(dx, dy)`` in ``[0, 2 * max_shift]`` (drawn from ``gen``
    when absent), so that several frames can share one shift.
    """
    if max_shift <= 0:
        return frames
    n, s = frames.shape[0], frames.shape[1]
    x = frames.permute(0, 3, 1, 2).float()
    x = torch.nn.functional.pad(x, (max_shift,) * 4, mode="replicate")
    if offsets is None:
        offsets = (
            torch.randint(0, 2 * max_shift + 1, (n,), generator=gen),
            torch.randint(0, 2 * max_shift + 1, (n,), generator=gen),
        )
    dx, dy = offsets
    out = torch.stack([x[i, :, dy[i] : dy[i] + s, dx[i] : dx[i] + s] for i in range(n)])
    return out.permute(0, 2, 3, 1).round().clamp(0, 255).to(torch.uint8)


@torch.no_grad()
def augmented_contexts(
    demos: TensorDictBase,
    codec: FrameAutoencoder,
    *,
    history: int,
    copies: int = 1,
    max_shift: int = 0,
    seed: int = 0,
    shift_mode: str = "episode",
) -> TensorDict:
    """Training contexts (history + targets) from demo macro-steps, with shift augmentation.

    Copy 0 is un-augmented; copies ``1..copies-1`` shift frames by up to ``max_shift``
    px before encoding: with ``shift_mode="episode"`` one shift per episode and copy,
    shared by all its frames (a context's history, current and next frame move
    together, as a camera offset would); with ``"frame"`` every frame independently
    (which turns the next-frame target into noise; kept to reproduce old releases).

    Examples:
        >>> demos = TensorDict({"pixels": torch.zeros(3, 16, 16, 3, dtype=torch.uint8),
        ...     ("next", "pixels"): torch.zeros(3, 16, 16, 3, dtype=torch.uint8),
        ...     "action": torch.zeros(3, 2, 8), "episode": torch.zeros(3, dtype=torch.long),
        ...     "macro_step": torch.arange(3), "proprio": torch.zeros(3, 18),
        ...     "task_cond": torch.zeros(3, 3)}, [3])
        >>> codec = FrameAutoencoder(image_size=16, latent_channels=2, latent_size=4, hidden=4)
        >>> augmented_contexts(demos, codec, history=2, copies=2, max_shift=2).shape
        torch.Size([6])
    """
    if shift_mode not in ("episode", "frame"):
        raise ValueError(f"shift_mode must be 'episode' or 'frame', got {shift_mode!r}")
    gen = torch.Generator().manual_seed(seed)
    keep = [k for k in ("action", "episode", "macro_step", "proprio", "task_cond", "scene_seed",
                        "action_mask") if k in demos.keys()]  # fmt: skip
    out = []
    for c in range(copies):
        shift = 0 if c == 0 else max_shift
        data = demos.select(*keep).clone()
        offsets = None
        if shift_mode == "episode" and shift > 0:
            episodes, inverse = torch.unique(demos["episode"].reshape(-1), return_inverse=True)
            d = torch.randint(0, 2 * shift + 1, (2, episodes.numel()), generator=gen)
            offsets = (d[0][inverse], d[1][inverse])
        for key, out_key in (("pixels", "latent"), (("next", "pixels"), ("next", "latent"))):
            data.set(out_key, codec.encode(_random_shift(demos[key], shift, gen, offsets=offsets)))
        ctx = build_history_contexts(data, history=history)
        if "action_mask" in data.keys():
            ctx.set("action_mask", data["action_mask"])
        out.append(ctx)
    return torch.cat(out, 0)


def _stats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    flat = x.reshape(-1, x.shape[-1]).float()
    return flat.mean(0), flat.std(0)


# ---------------------------------------------------------------------- training
def _train_loop(loss_fn, params, data: TensorDictBase, *, steps, batch_size, lr, seed, desc,
                progress, after_step=None, proprio_noise=None,
                proprio_dropout=None, sample_weight=None) -> list[float]:  # fmt: skip
    """AdamW + cosine decay over random minibatches of ``data``; returns per-step losses.

    ``proprio_noise``: a ``[P]`` std; each minibatch's ``"proprio"`` gets fresh
    Gaussian noise of that std. ``proprio_dropout``: ``(p, [P] fill)``; each
    context's proprio is replaced by ``fill`` with probability ``p``.
    ``sample_weight``: ``[N]`` relative probabilities of drawing each entry of
    ``data`` (``None``: uniform). All draw from the loop's seeded generator.
    """
    from tqdm.auto import tqdm

    opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: 0.5 * (1 + math.cos(math.pi * min(i, steps) / max(steps, 1)))
    )
    gen = torch.Generator().manual_seed(seed)
    losses = []
    bar = tqdm(range(steps), desc=desc, disable=not progress)
    for _ in bar:
        if sample_weight is None:
            idx = torch.randint(0, data.shape[0], (batch_size,), generator=gen)
        else:
            idx = torch.multinomial(sample_weight, batch_size, replacement=True, generator=gen)
        batch = data[idx]
        if proprio_noise is not None:
            proprio = batch["proprio"]
            noise = torch.randn(proprio.shape, generator=gen, dtype=proprio.dtype)
            batch.set("proprio", proprio + noise * proprio_noise)
        if proprio_dropout is not None:
            prob, fill = proprio_dropout
            drop = torch.rand(batch.shape[0], 1, generator=gen) < prob
            batch.set(
                "proprio", torch.where(drop, fill.to(batch["proprio"].dtype), batch["proprio"])
            )
        out = loss_fn(batch)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        opt.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        if after_step is not None:
            after_step()
        losses.append(float(total.detach()))
        if len(losses) % 50 == 0:
            bar.set_postfix(loss=sum(losses[-50:]) / 50)
    return losses


def fit_teacher(
    contexts: TensorDictBase,
    model_config: WAMConfig,
    *,
    steps: int,
    batch_size: int = 64,
    lr: float = 3e-4,
    video_steps: int = 10,
    action_steps: int = 10,
    seed: int = 0,
    proprio_noise: float = 0.0,
    proprio_dropout: float = 0.0,
    first_chunk_weight: float = 1.0,
    plan_mix: float = 0.0,
    action_proprio_dropout: float = 0.0,
    progress: bool = True,
) -> tuple[WorldActionModel, list[float]]:
    """Train a teacher WAM by flow matching (teacher forcing) on demo contexts.

    ``proprio_noise`` > 0 adds fresh Gaussian noise of that many (per-dimension)
    standard deviations to every minibatch's proprio; ``proprio_dropout`` > 0
    replaces a context's proprio by the data mean with that probability;
    ``first_chunk_weight`` != 1 draws contexts at ``"macro_step"`` 0 that many times
    as often as the others; ``plan_mix`` and ``action_proprio_dropout`` are
    :class:`WAMFlowMatchingLoss`'s. A residual
    ``model_config`` gets its ``plan_delta_std`` from the contexts.

    Returns the teacher (``sampler="euler"``) and its per-step loss curve.
    """
    torch.manual_seed(seed)
    teacher = WorldActionModel(
        model_config, sampler="euler", video_steps=video_steps, action_steps=action_steps
    )
    mean, std = _stats(contexts["target", "action_chunk"])
    pmean, pstd = _stats(contexts["proprio"])
    delta_std = None
    if model_config.plan_residual:
        delta = contexts["target", "video_plan"] - contexts["history", "latents"][:, -1:]
        delta_std = delta.transpose(0, 2).reshape(delta.shape[2], -1).std(1)
    teacher.set_normalization(
        action_mean=mean, action_std=std, proprio_mean=pmean, proprio_std=pstd,
        plan_delta_std=delta_std,
    )  # fmt: skip
    loss = WAMFlowMatchingLoss(
        teacher, plan_mix=plan_mix, action_proprio_dropout=action_proprio_dropout,
        generator=torch.Generator().manual_seed(seed + 1),
    )  # fmt: skip
    params = [p for p in teacher.parameters() if p.requires_grad]
    noise = pstd * proprio_noise if proprio_noise > 0 else None
    weight = None
    if first_chunk_weight != 1.0:
        if "macro_step" not in contexts.keys():
            raise KeyError("first_chunk_weight needs a 'macro_step' entry in the contexts")
        first = contexts["macro_step"].reshape(-1) == 0
        weight = torch.where(first, float(first_chunk_weight), 1.0)
    curve = _train_loop(loss, params, contexts, steps=steps, batch_size=batch_size, lr=lr,
                        seed=seed + 2, desc="teacher (flow matching)", progress=progress,
                        proprio_noise=noise,
                        proprio_dropout=(proprio_dropout, pmean) if proprio_dropout > 0 else None,
                        sample_weight=weight)  # fmt: skip
    teacher.eval()
    for p in teacher.parameters():
        p.requires_grad_(False)
    return teacher, curve


def distill_student(
    teacher: WorldActionModel,
    contexts: TensorDictBase,
    *,
    steps: int,
    batch_size: int = 32,
    lr: float = 1e-4,
    seed: int = 0,
    progress: bool = True,
) -> tuple[WorldActionModel, list[float]]:
    """Flash-WAM-style one-step student: teacher weights, consistency sampler, distilled.

    ``steps`` is the fixed distillation budget (0 gives the un-distilled one-step map).
    """
    student = WorldActionModel(
        copy.deepcopy(teacher.network), sampler="consistency", video_steps=1, action_steps=1
    )
    student.load_state_dict(teacher.state_dict())
    for p in student.parameters():
        p.requires_grad_(True)
    student.train()
    curve: list[float] = []
    if steps > 0:
        loss = WAMConsistencyLoss(
            student, teacher, generator=torch.Generator().manual_seed(seed + 1)
        )
        params = [p for p in loss.parameters() if p.requires_grad]
        updater = SoftUpdate(loss, eps=0.95).step
        curve = _train_loop(loss, params, contexts, steps=steps, batch_size=batch_size, lr=lr,
                            seed=seed + 2, desc="student (consistency)", progress=progress,
                            after_step=updater)  # fmt: skip
    student.eval()
    for p in student.parameters():
        p.requires_grad_(False)
    return student, curve


def screen_models(
    models: dict[str, WorldActionModel],
    codec: FrameAutoencoder,
    task: str,
    *,
    seeds,
    banks,
    max_macro_steps: int,
    out_path: str | Path | None = None,
    progress: bool = True,
    on_step=None,
):
    """Exact-paired screening of several WAMs on ``task`` (returns a ``PairedResult``)."""
    from torchrl_wamopd.evaluation import paired_evaluate

    cfg = next(iter(models.values())).config

    def env_fn():
        return make_wam_env(task, codec=codec, config=cfg, max_macro_steps=max_macro_steps)

    return paired_evaluate(
        {name: WAMPolicy(m) for name, m in models.items()},
        env_fn,
        seeds=list(seeds),
        noise_banks=list(banks),
        max_macro_steps=max_macro_steps,
        task=task,
        out_path=out_path,
        progress_bar=progress,
        on_step=on_step,
    )


# ---------------------------------------------------------------------- pipeline
def released_dir(task: str, root: str | Path | None = None) -> Path:
    """Folder of a task's release (``torchrl_wamopd/released/<task>`` by default)."""
    return Path(root) if root is not None else RELEASED_ROOT / task


def load_demo_data(config: ReleaseConfig, demos_dir: str | Path, *, progress: bool = True):
    """The first ``config.num_demos`` demo episodes at ``demos_dir`` (generated there if absent).

    Returns ``(demos [N] macro-steps, metadata)``; existing demos must match the task,
    chunk and image size of ``config`` (the error names the mismatch).
    """
    from torchrl_wamopd.envs.demos import generate_demos, load_demos, read_demo_metadata

    cfg, demos_dir = config, Path(demos_dir)
    if (demos_dir / "demos.json").exists():
        meta = read_demo_metadata(demos_dir)
        for k, want in (
            ("task", cfg.task),
            ("action_chunk", cfg.action_chunk),
            ("image_size", cfg.image_size),
            ("camera_fov", cfg.camera_fov),
            ("max_steps", cfg.demo_max_steps),
        ):
            if meta.get(k) != want:
                raise ValueError(
                    f"demos at {demos_dir} have {k}={meta.get(k)!r}, config wants {want!r}"
                )
        if meta["num_episodes"] < cfg.num_demos:
            raise ValueError(
                f"demos at {demos_dir} hold {meta['num_episodes']} < {cfg.num_demos} episodes"
            )
        rb = load_demos(demos_dir)
    else:
        rb = generate_demos(cfg.task, cfg.num_demos, out_dir=demos_dir, action_chunk=cfg.action_chunk,
                            image_size=cfg.image_size, camera_fov=cfg.camera_fov, seed=cfg.demo_seed,
                            max_steps=cfg.demo_max_steps, progress=progress)  # fmt: skip
        meta = read_demo_metadata(demos_dir)
    demos = rb[:]
    keep = torch.unique(demos["episode"])[: cfg.num_demos]
    return demos[torch.isin(demos["episode"], keep)], meta


def train_codec(config: ReleaseConfig, demos: TensorDictBase, *, progress: bool = True):
    """Fit and freeze the frame codec on the demo frames; returns ``(codec, mse curve)``."""
    torch.manual_seed(config.seed)
    codec = FrameAutoencoder(config.codec_config())
    frames = torch.cat([demos["pixels"], demos["next", "pixels"][-1:]], 0)
    curve = fit_frame_autoencoder(codec, frames, epochs=config.codec_epochs, batch_size=64,
                                  foreground_weight=config.codec_foreground_weight,
                                  generator=torch.Generator().manual_seed(config.seed),
                                  progress=progress)  # fmt: skip
    return codec.freeze(), curve


def demo_contexts(
    config: ReleaseConfig, demos: TensorDictBase, codec: FrameAutoencoder
) -> TensorDict:
    """Augmented training contexts of the release (see :func:`augmented_contexts`)."""
    return augmented_contexts(demos, codec, history=config.history, copies=config.augment_copies,
                              max_shift=config.pixel_shift, seed=config.seed,
                              shift_mode=config.shift_mode)  # fmt: skip


def train_teacher(config: ReleaseConfig, contexts: TensorDictBase, *, progress: bool = True):
    """The release's teacher on ``contexts``; returns ``(teacher, loss curve)``."""
    mcfg = config.model_config(action_dim=contexts["target", "action_chunk"].shape[-1],
                               proprio_dim=contexts["proprio"].shape[-1],
                               task_cond_dim=contexts["task_cond"].shape[-1])  # fmt: skip
    return fit_teacher(contexts, mcfg, steps=config.teacher_steps, batch_size=config.teacher_batch_size,
                       lr=config.teacher_lr, video_steps=config.teacher_video_steps,
                       action_steps=config.teacher_action_steps, seed=config.seed,
                       proprio_noise=config.proprio_noise,
                       proprio_dropout=config.proprio_dropout,
                       first_chunk_weight=config.first_chunk_weight,
                       plan_mix=config.plan_mix,
                       action_proprio_dropout=config.action_proprio_dropout,
                       progress=progress)  # fmt: skip


def train_student(config: ReleaseConfig, teacher: WorldActionModel, contexts: TensorDictBase, *,
                  progress: bool = True):  # fmt: skip
    """The released student distilled from ``teacher``; returns ``(student, loss curve)``."""
    return distill_student(teacher, contexts, steps=config.student_steps,
                           batch_size=config.student_batch_size, lr=config.student_lr,
                           seed=config.seed, progress=progress)  # fmt: skip


_STAGES = ("codec", "teacher", "student")
_STAGE_FIELDS = {
    "codec": ("task", "num_demos", "demo_seed", "demo_max_steps", "action_chunk", "image_size", "camera_fov", "latent_channels",
              "latent_size", "codec_hidden", "codec_epochs", "codec_foreground_weight", "seed"),
    "teacher": ("history", "num_blocks", "width", "num_heads", "patch_size", "history_actions",
                "plan_residual", "shift_mode", "plan_mix", "action_proprio_dropout", "pixel_shift", "proprio_noise", "proprio_dropout", "first_chunk_weight", "augment_copies", "teacher_steps", "teacher_batch_size",
                "teacher_lr", "teacher_video_steps", "teacher_action_steps"),
    "student": ("student_steps", "student_batch_size", "student_lr"),
}  # fmt: skip
"""Config fields each release stage depends on (a rerun retrains from the first changed)."""


def _with_defaults(config_cls, values: dict) -> dict:
    """``values`` completed with ``config_cls``'s defaults for the fields it lacks."""
    defaults = {
        f.name: f.default for f in fields(config_cls) if f.default is not dataclasses.MISSING
    }
    return {**defaults, **values}


def release(
    config: ReleaseConfig,
    *,
    out_dir: str | Path,
    demos_dir: str | Path | None = None,
    progress: bool = True,
    command: str | None = None,
) -> dict:
    """Run the whole release of one task and return its model card.

    Writes ``codec/``, ``teacher/``, ``student/``, ``card.json`` and ``card.md`` into
    ``out_dir`` (demos and screening results under ``out_dir/work`` unless
    ``demos_dir`` names demonstrations generated with the same settings).
    """
    cfg = config
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg_path = out_dir / "release_config.json"
    # An interrupted release continues: stages whose checkpoints exist are loaded, not
    # retrained -- but only for the very same config.
    previous = read_json(cfg_path) if cfg_path.exists() else None
    resume = previous is not None
    now = cfg.to_dict()
    atomic_write_json(cfg_path, now)
    curves_path = out_dir / "work" / "curves.json"
    curves = read_json(curves_path) if resume and curves_path.exists() else {}
    timings = read_json(out_dir / "work" / "timings.json") if resume and (
        out_dir / "work" / "timings.json").exists() else {}  # fmt: skip
    reused: set[str] = set()

    def done(name: str, weights: str) -> bool:
        # a stage is reused when it and every earlier stage ran with the same fields
        fields_ = [f for st in _STAGES[: _STAGES.index(name) + 1] for f in _STAGE_FIELDS[st]]
        same = previous is not None and all(previous.get(f) == now[f] for f in fields_)
        if same and (out_dir / name / weights).exists():
            reused.add(name)
            return True
        curves.pop(name, None)
        timings.pop(f"{name}_s", None)
        return False

    def record(stage: str, t_start: float, curve=None) -> None:
        timings[f"{stage}_s"] = round(time.time() - t_start, 1)
        if curve is not None:
            curves[stage] = curve
        (out_dir / "work").mkdir(parents=True, exist_ok=True)
        atomic_write_json(curves_path, curves)
        atomic_write_json(out_dir / "work" / "timings.json", timings)

    t0 = time.time()
    demos, meta = load_demo_data(cfg, demos_dir or out_dir / "work" / "demos", progress=progress)
    timings.setdefault("demos_s", round(time.time() - t0, 1))
    t = time.time()
    if done("codec", "codec.safetensors"):
        codec = FrameAutoencoder.from_pretrained(out_dir / "codec")
    else:
        codec, codec_curve = train_codec(cfg, demos, progress=progress)
        codec.save_pretrained(out_dir / "codec")
        record("codec", t, codec_curve)
    t = time.time()
    contexts = demo_contexts(cfg, demos, codec)
    if done("teacher", "model.safetensors"):
        teacher = WorldActionModel.from_pretrained(out_dir / "teacher")
    else:
        teacher, teacher_curve = train_teacher(cfg, contexts, progress=progress)
        teacher.save_pretrained(out_dir / "teacher")
        record("teacher", t, teacher_curve)
    t = time.time()
    if done("student", "model.safetensors"):
        student = WorldActionModel.from_pretrained(out_dir / "student")
    else:
        student, student_curve = train_student(cfg, teacher, contexts, progress=progress)
        student.save_pretrained(out_dir / "student")
        record("student", t, student_curve)
    codec_curve = curves.get("codec", [])
    teacher_curve = curves.get("teacher", [])
    student_curve = curves.get("student", [])
    t = time.time()
    screen_path = out_dir / "work" / "screening.json"
    screen_fields = ("screening_seeds", "screening_banks", "max_macro_steps")
    same_screen = previous is not None and all(previous.get(f) == now[f] for f in screen_fields)
    if screen_path.exists() and not (reused == set(_STAGES) and same_screen):
        screen_path.unlink()  # other models or seeds: screen afresh
    models = {"teacher": teacher, "student": student}
    recorders = {name: PlanRecorder(name, context_keys=m.in_keys) for name, m in models.items()}

    def record_plans(**step):
        recorders[step["policy"]](**step)

    result = screen_models(models, codec, cfg.task,
                           seeds=cfg.screening_seeds, banks=cfg.screening_banks,
                           max_macro_steps=cfg.max_macro_steps,
                           out_path=screen_path, progress=progress,
                           on_step=record_plans)  # fmt: skip
    timings["screening_s"] = round(time.time() - t, 1)
    plan_diag = {}
    for name, m in models.items():
        if recorders[name].plans:
            plan_diag[name] = recorded_diagnostics(m, recorders[name], codec)
        else:  # screening reused from disk: roll out once more for the plans
            plan_diag[name] = plan_quality(
                m, codec, lambda m=m: make_wam_env(cfg.task, codec=codec, config=m.config,
                                                   max_macro_steps=cfg.max_macro_steps),
                seeds=cfg.screening_seeds, banks=cfg.screening_banks,
                max_macro_steps=cfg.max_macro_steps, task=cfg.task)  # fmt: skip
    from torchrl_wamopd.evaluation.reliance import input_reliance

    plain = contexts[: contexts.shape[0] // max(cfg.augment_copies, 1)]  # un-augmented copy
    reliance = {name: input_reliance(m, plain, seed=cfg.seed)
                for name, m in (("teacher", teacher), ("student", student))}  # fmt: skip
    timings["total_s"] = round(sum(v for k, v in timings.items() if k != "total_s"), 1)
    n_units = len(cfg.screening_seeds) * len(cfg.screening_banks)
    card = {
        "schema": CARD_SCHEMA,
        "task": cfg.task,
        "command": command or " ".join(shlex.quote(a) for a in sys.argv),
        "release_config": now,
        "model_config": asdict(teacher.config),
        "codec_config": asdict(codec.config),
        "teacher_sampler": teacher.sampler_config(),
        "student_sampler": student.sampler_config(),
        "data": {
            "demos": int(torch.unique(demos["episode"]).numel()),
            "demo_transitions": int(demos.shape[0]),
            "training_contexts": int(contexts.shape[0]),
            "demo_scene_seeds": sorted({int(s) for s in demos["scene_seed"].reshape(-1).tolist()})[
                :1
            ]
            + sorted({int(s) for s in demos["scene_seed"].reshape(-1).tolist()})[-1:],
            "planner_successes": meta.get("planner_successes"),
            "planner_failures": meta.get("planner_failures"),
            "replay_failures": meta.get("replay_failures"),
        },
        "training": {
            "codec_final_mse": codec_curve[-1] if codec_curve else None,
            "teacher_final_loss": (sum(teacher_curve[-100:]) / len(teacher_curve[-100:]))
            if teacher_curve
            else None,
            "student_final_loss": (sum(student_curve[-50:]) / len(student_curve[-50:]))
            if student_curve
            else None,
        },
        "screening": {
            "seeds": list(cfg.screening_seeds),
            "banks": list(cfg.screening_banks),
            "units": n_units,
            "teacher_success": result.success_rate("teacher"),
            "student_success": result.success_rate("student"),
            "teacher_successes": int(sum(result.outcomes("teacher"))),
            "student_successes": int(sum(result.outcomes("student"))),
        },
        "input_reliance": reliance,
        "plan_diagnostics": {"seeds": "screening", **plan_diag},
        "wall_time_s": timings,
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "platform": platform.platform(),
        },  # fmt: skip
    }
    gap = card["screening"]["teacher_success"] - card["screening"]["student_success"]
    card["screening"]["gap_pp"] = round(100 * gap, 1)
    atomic_write_text(out_dir / "card.md", card_markdown(card))
    atomic_write_json(out_dir / "card.json", card)  # last: a card.json means a whole release
    return card


def _reliance_lines(reliance: dict | None) -> list[str]:
    if not reliance:
        return []
    names = list(next(iter(reliance.values())))
    return [
        "## Input reliance (normalised action MSE on the un-augmented demo contexts)",
        "",
        "An input the model uses raises the error when it is destroyed "
        "(`torchrl_wamopd.evaluation.input_reliance`).",
        "",
        "| model | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
        *(
            f"| {who} | " + " | ".join(f"{r[n]:.4f}" for n in names) + " |"
            for who, r in reliance.items()
        ),  # fmt: skip
        "",
    ]


def plan_diagnostic_lines(diag: dict | None) -> list[str]:
    """Markdown table of a card's ``plan_diagnostics`` (``[]`` for cards without them)."""
    if not diag:
        return []
    rows = [(who, d) for who, d in diag.items() if isinstance(d, dict)]
    lines = [
        f"## Video plan diagnostics (closed-loop roll-outs on the {diag.get('seeds', '')} seeds)",
        "",
        "Plan MSE to the real next latent against copying the latest frame "
        "(`evaluation.plan_quality`, target ratio <= 0.5); action change under another "
        "context's plan against two action-noise draws (`evaluation.plan_reliance`, "
        "target >= 2; reliance 1 = plan ignored).",
        "",
        "| model | contexts | plan MSE | copy MSE | mean-frame MSE | ratio | other-plan change / "
        "noise spread | real-future change / noise spread | reliance |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for who, d in rows:
        r = d.get("reliance", {})
        lines.append(
            f"| {who} | {d['contexts']} | {d['plan_mse']:.4f} | {d['copy_mse']:.4f} | "
            f"{d['mean_frame_mse']:.4f} | {d['ratio']:.3f} | {r.get('other_plan_ratio', '')} | "
            f"{r.get('real_future_ratio', '')} | {r.get('reliance', '')} |"
        )
    return [*lines, ""]


def card_markdown(card: dict) -> str:
    """The Markdown model card."""
    s = card["screening"]
    cfg = card["release_config"]
    lines = [
        f"# Released WAM pair: {card['task']}",
        "",
        f"Made by: `{card['command']}`",
        "",
        "| | success on screening seeds | units |",
        "|---|---|---|",
        f"| teacher (Euler {card['teacher_sampler']['video_steps']}/{card['teacher_sampler']['action_steps']} steps) "
        f"| {100 * s['teacher_success']:.1f}% ({s['teacher_successes']}/{s['units']}) | {s['units']} |",
        f"| released student (one step) | {100 * s['student_success']:.1f}% ({s['student_successes']}/{s['units']}) "
        f"| {s['units']} |",
        "",
        f"Teacher - student gap: {s['gap_pp']:+.1f} pp.",
        "",
        "## Data",
        "",
        f"- {card['data']['demos']} motion-planner demos ({card['data']['demo_transitions']} macro-steps of "
        f"{cfg['action_chunk']} actions), {card['data']['training_contexts']} training contexts "
        f"({cfg['augment_copies']} copies, +-{cfg['pixel_shift']} px shift).",
        f"- Teacher: flow matching, {cfg['teacher_steps']} steps x batch {cfg['teacher_batch_size']}.",
        f"- Student: consistency distillation, fixed budget {cfg['student_steps']} steps x batch "
        f"{cfg['student_batch_size']}.",
        f"- Screening seeds {s['seeds'][0]}..{s['seeds'][-1]}, banks {s['banks']}.",
        "",
        *_reliance_lines(card.get("input_reliance")),
        *plan_diagnostic_lines(card.get("plan_diagnostics")),
        "## Wall time (s)",
        "",
        "| " + " | ".join(card["wall_time_s"]) + " |",
        "|" + "---|" * len(card["wall_time_s"]),
        "| " + " | ".join(str(v) for v in card["wall_time_s"].values()) + " |",
        "",
    ]
    return "\n".join(lines)


def load_released(
    task: str | None = None, *, path: str | Path | None = None
) -> tuple[WorldActionModel, WorldActionModel, FrameAutoencoder, dict]:
    """Load a released ``(student, teacher, codec, card)``; checks the card against the configs.

    Args:
        task: a task with a release inside the package (``torchrl_wamopd/released``).

    Keyword Args:
        path: a release folder instead (e.g. one written by ``wamopd release``).

    Raises:
        FileNotFoundError: no release for ``task`` / at ``path`` (names the folder).
        ValueError: the card does not match the stored configs.
    """
    if path is None:
        if task is None:
            raise ValueError("give a task or a path")
        path = released_dir(task)
    path = Path(path)
    card_path = path / "card.json"
    if not card_path.is_file():
        available = sorted(p.name for p in RELEASED_ROOT.glob("*") if (p / "card.json").exists())
        raise FileNotFoundError(
            f"no released checkpoint at {path} (missing card.json); released tasks: {available}"
        )
    card = read_json(card_path)
    codec = FrameAutoencoder.from_pretrained(path / "codec")
    teacher = WorldActionModel.from_pretrained(path / "teacher")
    student = WorldActionModel.from_pretrained(path / "student")
    # (a card written before a config field existed holds no entry for it: its default)
    model_config = _with_defaults(type(teacher.config), card["model_config"])
    if asdict(teacher.config) != model_config or asdict(student.config) != model_config:
        raise ValueError(
            f"{card_path}: model_config does not match the stored teacher/student configs"
        )
    if asdict(codec.config) != _with_defaults(type(codec.config), card["codec_config"]):
        raise ValueError(f"{card_path}: codec_config does not match {path / 'codec'}")
    for m in (teacher, student, codec):
        m.eval()
        for p in m.parameters():
            p.requires_grad_(False)
    return student, teacher, codec, card
