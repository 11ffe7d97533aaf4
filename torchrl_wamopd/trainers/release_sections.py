"""The sections of :class:`~torchrl_wamopd.trainers.ReleaseConfig` (each checks its fields).

Examples:
    >>> ReleaseModelConfig().width, ReleaseStudentConfig().student_lr
    (64, 0.0001)
    >>> ReleaseTeacherConfig(shift_mode="pixel")
    Traceback (most recent call last):
    ...
    ValueError: ReleaseTeacherConfig.shift_mode='pixel' is not 'episode' or 'frame'
"""

from __future__ import annotations

from dataclasses import dataclass, field

from torchrl_wamopd.utils.checks import (
    DEMO_SEEDS,
    SCREENING_SEEDS,
    check_float,
    check_int,
    check_seed,
    check_seeds,
    screening_seeds,
)

__all__ = [
    "ReleaseCodecConfig",
    "ReleaseDemosConfig",
    "ReleaseModelConfig",
    "ReleaseScreeningConfig",
    "ReleaseStudentConfig",
    "ReleaseTeacherConfig",
    "ReleaseTemperatureConfig",
]


def _ints(obj, names, low: int) -> None:
    n = type(obj).__name__
    for name in names:
        setattr(obj, name, check_int(getattr(obj, name), f"{n}.{name}", low=low))


def _positive(obj, names) -> None:
    n = type(obj).__name__
    for name in names:
        value = check_float(getattr(obj, name), f"{n}.{name}")
        if not value > 0:
            raise ValueError(f"{n}.{name} must be > 0, got {value}")
        setattr(obj, name, value)


@dataclass
class ReleaseDemosConfig:
    """The demonstrations: the motion planner's, or a ManiSkill trajectory file's.

    Attributes:
        num_demos: demonstrations (scene seeds ``demo_seed, demo_seed + 1, ...``; with
            ``demo_file``, the file's first ``num_demos`` episodes that reproduce).
        demo_seed: the first demo scene seed (inside the demo split).
        demo_max_steps: control-step limit of a demo (longer plans count as failures);
            DrawSVG-v1's plans run 460-500 steps.
        demo_file: a ManiSkill trajectory file (``.h5``, its ``.json`` beside it, as
            ``RecordEpisode`` writes them) whose episodes, replayed in the project's env,
            replace the motion planner (``None``: the planner); see
            :func:`~torchrl_wamopd.envs.trajectory_demos.import_maniskill_demos`.
    """

    num_demos: int = 150
    demo_seed: int = 0
    demo_max_steps: int = 400
    demo_file: str | None = None

    def __post_init__(self):
        n = type(self).__name__
        if self.demo_file is not None:
            if not isinstance(self.demo_file, str) or not self.demo_file.endswith(".h5"):
                raise ValueError(
                    f"{n}.demo_file={self.demo_file!r} is not a ManiSkill trajectory file (.h5)"
                )
        if self.demo_max_steps < 1:
            raise ValueError(f"{n}.demo_max_steps={self.demo_max_steps} is not positive")
        _ints(self, ("num_demos",), 1)
        self.demo_seed = check_seed(self.demo_seed, f"{n}.demo_seed")
        if self.demo_seed + self.num_demos * 2 > DEMO_SEEDS.stop:
            raise ValueError(
                f"{n}.demo_seed={self.demo_seed} with num_demos={self.num_demos} can reach past "
                f"the demo split [0, {DEMO_SEEDS.stop}) (screening seeds start there)"
            )


@dataclass
class ReleaseCodecConfig:
    """The frame codec.

    Attributes:
        latent_channels, latent_size: the latent's shape.
        codec_hidden: the codec's width.
        codec_epochs: training epochs.
        codec_foreground_weight: reconstruction weight of the foreground (small
            objects survive the codec).
    """

    latent_channels: int = 8
    latent_size: int = 8
    codec_hidden: int = 16
    codec_epochs: int = 40
    codec_foreground_weight: float = 20.0

    def __post_init__(self):
        _ints(self, ("latent_channels", "latent_size", "codec_hidden", "codec_epochs"), 1)


@dataclass
class ReleaseModelConfig:
    """The WAM (sized for a 2-core CPU: ~0.3 s per teacher step at batch 32).

    Attributes:
        history: past frames read.
        num_blocks, width, num_heads, patch_size: the transformer.
        history_actions: see ``WAMConfig.history_actions`` (copycat).
        plan_residual: the video branch as a residual world model
            (``WAMConfig.plan_residual``).
    """

    history: int = 2
    num_blocks: int = 3
    width: int = 64
    num_heads: int = 4
    patch_size: int = 4
    history_actions: bool = False
    plan_residual: bool = True

    def __post_init__(self):
        _ints(self, ("history", "num_blocks", "width", "num_heads", "patch_size"), 1)


@dataclass
class ReleaseTeacherConfig:
    """The flow-matching teacher's training.

    Attributes:
        pixel_shift: random-shift augmentation (pixels).
        shift_mode: ``"episode"``: one random shift per episode and augmented copy,
            shared by every frame of it (current, history and next frame move
            together, so the next-frame target is a prediction, not noise);
            ``"frame"``: each frame shifted independently.
        plan_mix: probability that a training context's action branch reads the
            model's own detached plan estimate instead of the real next latent
            (``WAMFlowMatchingLoss.plan_mix``).
        action_proprio_dropout: probability that a training context's action branch
            runs without its proprio token (``WAMFlowMatchingLoss.action_proprio_dropout``).
        proprio_noise: Gaussian noise on the training proprio, in units of each dim's
            std (0: off), against a proprio shortcut.
        proprio_dropout: probability that a training context's proprio is replaced by
            the data mean (modality dropout).
        first_chunk_weight: sampling weight of first-macro-step contexts relative to
            the others (1: uniform).
        augment_copies: augmented copies of each demo.
        teacher_steps, teacher_batch_size, teacher_lr: the optimiser.
        teacher_video_steps, teacher_action_steps: sampler steps of the two branches.
    """

    pixel_shift: int = 4
    shift_mode: str = "episode"
    plan_mix: float = 0.5
    action_proprio_dropout: float = 0.0
    proprio_noise: float = 0.0
    proprio_dropout: float = 0.0
    first_chunk_weight: float = 1.0
    augment_copies: int = 4
    teacher_steps: int = 10000
    teacher_batch_size: int = 32
    teacher_lr: float = 3e-4
    teacher_video_steps: int = 10
    teacher_action_steps: int = 10

    def __post_init__(self):
        n = type(self).__name__
        if not 0.0 <= self.proprio_dropout <= 1.0:
            raise ValueError(f"{n}.proprio_dropout={self.proprio_dropout} is not in [0, 1]")
        if self.proprio_noise < 0:
            raise ValueError(f"{n}.proprio_noise={self.proprio_noise} is negative")
        if self.shift_mode not in ("episode", "frame"):
            raise ValueError(f"{n}.shift_mode={self.shift_mode!r} is not 'episode' or 'frame'")
        for name in ("plan_mix", "action_proprio_dropout"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{n}.{name}={getattr(self, name)} is not in [0, 1]")
        if not self.first_chunk_weight > 0:
            raise ValueError(f"{n}.first_chunk_weight={self.first_chunk_weight} is not positive")
        _ints(self, ("augment_copies", "teacher_batch_size", "teacher_video_steps",
                     "teacher_action_steps"), 1)  # fmt: skip
        _ints(self, ("pixel_shift", "teacher_steps"), 0)
        _positive(self, ("teacher_lr",))


@dataclass
class ReleaseStudentConfig:
    """The consistency-distilled student (a fixed budget).

    Attributes:
        student_steps, student_batch_size, student_lr: the optimiser.
    """

    student_steps: int = 200
    student_batch_size: int = 32
    student_lr: float = 1e-4

    def __post_init__(self):
        _ints(self, ("student_batch_size",), 1)
        _ints(self, ("student_steps",), 0)
        _positive(self, ("student_lr",))


@dataclass
class ReleaseScreeningConfig:
    """The screening split of the release rule.

    Attributes:
        screening_seeds: scene seeds (screening split; not empty).
        screening_banks: noise banks.
        max_macro_steps: episode length in macro-steps.
    """

    screening_seeds: tuple[int, ...] = field(default_factory=screening_seeds)
    screening_banks: tuple[int, ...] = (0,)
    max_macro_steps: int = 20

    def __post_init__(self):
        n = type(self).__name__
        _ints(self, ("max_macro_steps",), 1)
        self.screening_seeds = check_seeds(
            self.screening_seeds, f"{n}.screening_seeds", split=SCREENING_SEEDS
        )
        if not self.screening_seeds:
            raise ValueError(f"{n}.screening_seeds is empty: the release rule needs them")
        self.screening_banks = tuple(
            check_int(b, f"{n}.screening_banks[{i}]", low=0)
            for i, b in enumerate(self.screening_banks)
        )


@dataclass
class ReleaseTemperatureConfig:
    """The deployment temperature: the noise scale with the most successes on these units.

    Attributes:
        temperature_seeds: scene seeds (disjoint from the screening seeds).
        temperature_banks: noise banks.
        noise_scales: the candidate scales (empty: scale 1).
    """

    temperature_seeds: tuple[int, ...] = tuple(range(900_100, 900_120))
    temperature_banks: tuple[int, ...] = (0,)
    noise_scales: tuple[float, ...] = (1.0, 0.8, 0.6, 0.4, 0.2, 0.0)

    def __post_init__(self):
        n = type(self).__name__
        self.temperature_seeds = check_seeds(
            self.temperature_seeds, f"{n}.temperature_seeds", split=SCREENING_SEEDS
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
