"""ReleaseConfig: everything that determines a release, validated at construction."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from torchrl_wamopd.models import CodecConfig, WAMConfig
from torchrl_wamopd.trainers.config_tree import SectionedConfig, sectioned
from torchrl_wamopd.trainers.release_sections import (
    ReleaseCodecConfig,
    ReleaseDemosConfig,
    ReleaseModelConfig,
    ReleaseScreeningConfig,
    ReleaseStudentConfig,
    ReleaseTeacherConfig,
    ReleaseTemperatureConfig,
)
from torchrl_wamopd.utils.checks import check_int, check_seed, check_tasks

__all__ = ["ReleaseConfig"]


@sectioned
@dataclass
class ReleaseConfig(SectionedConfig):
    """Everything that determines a release (the model card stores it verbatim).

    The fields shared by every stage and seven sections (given as their dataclasses or
    as mappings of their fields); the flat layout (every leaf at the top level, the
    layout before sections) is read by :meth:`from_dict` and the constructor's keywords.

    Attributes:
        task: ManiSkill task id (of a multi-task release: its first task).
        tasks: ``None`` for a single-task release; two or more tasks for one
            task-conditioned pair over all of them (``task`` must be the first): one
            codec, one teacher, one student trained on every task's demos, whose
            ``"task_cond"`` ends with the task's one-hot (``WAMConfig.tasks``); screened,
            gated and reported per task, with one deployment temperature per model
            chosen on every task's temperature units together.
        seed: seeds demos order, codec, teacher and student training.
        action_chunk: control steps per macro-step.
        image_size: camera image side; ``image_size / codec.latent_size`` must be a power of
            two (the codec halves the frame once per stride-2 convolution).
        camera_fov: ``None``: the task's camera; see ``ManiSkillEnv(camera_fov)``.
        demos: :class:`~torchrl_wamopd.trainers.release_sections.ReleaseDemosConfig`.
        codec: :class:`~torchrl_wamopd.trainers.release_sections.ReleaseCodecConfig`.
        model: :class:`~torchrl_wamopd.trainers.release_sections.ReleaseModelConfig`.
        teacher: :class:`~torchrl_wamopd.trainers.release_sections.ReleaseTeacherConfig`.
        student: :class:`~torchrl_wamopd.trainers.release_sections.ReleaseStudentConfig`.
        screening: :class:`~torchrl_wamopd.trainers.release_sections.ReleaseScreeningConfig`.
        temperature: :class:`~torchrl_wamopd.trainers.release_sections.ReleaseTemperatureConfig`.

    Examples:
        >>> cfg = ReleaseConfig(task="PushCube-v1")
        >>> cfg.model_config().chunk, cfg.codec_config().latent_shape
        (8, (8, 8, 8))
        >>> ReleaseConfig.from_dict(cfg.to_dict()) == cfg
        True
        >>> ReleaseConfig.from_dict({"width": 32}) == ReleaseConfig(model={"width": 32})
        True
        >>> ReleaseConfig(teacher={"plan_mix": 2.0})
        Traceback (most recent call last):
        ...
        ValueError: ReleaseConfig.teacher.plan_mix=2.0 is not in [0, 1]
    """

    sections = {
        "demos": ReleaseDemosConfig,
        "codec": ReleaseCodecConfig,
        "model": ReleaseModelConfig,
        "teacher": ReleaseTeacherConfig,
        "student": ReleaseStudentConfig,
        "screening": ReleaseScreeningConfig,
        "temperature": ReleaseTemperatureConfig,
    }

    task: str = "PushCube-v1"
    tasks: tuple[str, ...] | None = None
    seed: int = 0
    action_chunk: int = 8
    image_size: int = 64
    camera_fov: float | None = None
    demos: ReleaseDemosConfig = field(default_factory=ReleaseDemosConfig)
    codec: ReleaseCodecConfig = field(default_factory=ReleaseCodecConfig)
    model: ReleaseModelConfig = field(default_factory=ReleaseModelConfig)
    teacher: ReleaseTeacherConfig = field(default_factory=ReleaseTeacherConfig)
    student: ReleaseStudentConfig = field(default_factory=ReleaseStudentConfig)
    screening: ReleaseScreeningConfig = field(default_factory=ReleaseScreeningConfig)
    temperature: ReleaseTemperatureConfig = field(default_factory=ReleaseTemperatureConfig)

    def __post_init__(self):
        self.coerce_sections()
        n = "ReleaseConfig"
        if self.tasks is not None:
            self.tasks = check_tasks(self.tasks, f"{n}.tasks")
            if self.task != self.tasks[0]:
                raise ValueError(
                    f"{n}.task={self.task!r} must be the first of tasks={list(self.tasks)} "
                    "(a multi-task release is named by its first task)"
                )
        if self.camera_fov is not None and not 0.0 < float(self.camera_fov) < math.pi:
            raise ValueError(f"{n}.camera_fov={self.camera_fov} is not in (0, pi) radians")
        for name in ("action_chunk", "image_size"):
            setattr(self, name, check_int(getattr(self, name), f"{n}.{name}", low=1))
        self.seed = check_seed(self.seed, f"{n}.seed")
        try:  # the codec's shape: image_size / codec.latent_size a power of two
            self.codec_config()
        except (TypeError, ValueError) as err:
            raise type(err)(
                f"{n}.image_size={self.image_size} with codec.latent_size="
                f"{self.codec.latent_size} is not a codec the release can train: {err}"
            ) from err
        shared = sorted(
            set(self.temperature.temperature_seeds) & set(self.screening.screening_seeds)
        )
        if shared:
            raise ValueError(
                f"{n}.temperature.temperature_seeds share {shared[:5]} with "
                "screening.screening_seeds: the temperature must be chosen on units no other "
                "choice of the release uses"
            )

    def codec_config(self) -> CodecConfig:
        """The frame codec's config."""
        return CodecConfig(
            image_size=self.image_size,
            camera_fov=self.camera_fov,
            latent_channels=self.codec.latent_channels,
            latent_size=self.codec.latent_size,
            hidden=self.codec.codec_hidden,
        )

    def model_config(
        self, *, action_dim: int = 8, proprio_dim: int = 18, task_cond_dim: int = 3
    ) -> WAMConfig:
        """The WAM's config (dims of the task's env; ``task_cond_dim`` counts a multi-task one-hot)."""
        return WAMConfig(
            num_blocks=self.model.num_blocks,
            width=self.model.width,
            num_heads=self.model.num_heads,
            patch_size=self.model.patch_size,
            history=self.model.history,
            chunk=self.action_chunk,
            action_dim=action_dim,
            latent_channels=self.codec.latent_channels,
            latent_size=self.codec.latent_size,
            proprio_dim=proprio_dim,
            task_cond_dim=task_cond_dim,
            history_actions=self.model.history_actions,
            plan_residual=self.model.plan_residual,
            tasks=self.tasks,
        )
