"""ReleaseConfig: everything that determines a release, validated at construction."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from torchrl_wamopd.models import CodecConfig, WAMConfig
from torchrl_wamopd.trainers.config import JsonConfig
from torchrl_wamopd.utils.checks import (
    DEMO_SEEDS,
    SCREENING_SEEDS,
    check_float,
    check_int,
    check_seed,
    check_seeds,
    screening_seeds,
)

__all__ = ["ReleaseConfig"]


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
    screening_seeds: tuple[int, ...] = field(default_factory=screening_seeds)
    screening_banks: tuple[int, ...] = (0,)
    max_macro_steps: int = 20
    # deployment temperature: the noise scale with the most successes on these units
    # (disjoint from the screening seeds); an empty noise_scales keeps scale 1
    temperature_seeds: tuple[int, ...] = tuple(range(900_100, 900_120))
    temperature_banks: tuple[int, ...] = (0,)
    noise_scales: tuple[float, ...] = (1.0, 0.8, 0.6, 0.4, 0.2, 0.0)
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

        self.temperature_seeds = check_seeds(
            self.temperature_seeds, f"{n}.temperature_seeds", split=SCREENING_SEEDS
        )
        shared = sorted(set(self.temperature_seeds) & set(self.screening_seeds))
        if shared:
            raise ValueError(
                f"{n}.temperature_seeds share {shared[:5]} with screening_seeds: the temperature "
                "must be chosen on units no other choice of the release uses"
            )
        self.temperature_banks = tuple(
            check_int(b, f"{n}.temperature_banks[{i}]", low=0)
            for i, b in enumerate(self.temperature_banks)
        )
        self.noise_scales = tuple(
            check_float(v, f"{n}.noise_scales[{i}]", low=0.0)
            for i, v in enumerate(self.noise_scales)
        )
        if self.noise_scales and not self.temperature_seeds:
            raise ValueError(f"{n}.noise_scales needs temperature_seeds to choose on")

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
