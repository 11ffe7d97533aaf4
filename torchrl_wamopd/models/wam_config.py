"""The configuration of a :class:`~torchrl_wamopd.models.transformer.WorldActionTransformer`.

Torch-free, so configs that name a model (a release's) import without torch.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["WAMConfig"]


@dataclass
class WAMConfig:
    """Configuration that fully determines a transformer checkpoint.

    Attributes:
        num_blocks: N shared transformer blocks.
        width: token width D.
        num_heads: attention heads (``width % num_heads == 0``).
        history: K, number of (latent, executed chunk) history entries.
        chunk: H, actions per chunk.
        action_dim: A.
        latent_channels: C of the codec latent.
        latent_size: h = w of the codec latent.
        plan_frames: F, latent frames in a video plan.
        proprio_dim: P.
        task_cond_dim: G (0 disables the task token).
        patch_size: latent patch side p; a frame is ``(h/p)*(w/p)`` tokens.
        mlp_ratio: MLP hidden width / D.
        history_actions: attend to the executed chunks of the history. ``False``
            masks those tokens out, so the next chunk must be read from the frames
            and proprio: with past actions visible, a behaviour-cloned WAM learns to
            continue them ("copycat") and ignores the image.
        plan_residual: the video branch is a world model in *residual* space: its
            flow runs on the normalised change from the latest history latent, and
            its head predicts that change's clean value (x0-prediction) rather than
            a velocity, so a head that outputs zero plans "the latest frame again"
            (the copy baseline) and every improvement is a prediction of motion.
            ``False`` is the original velocity head on absolute latents.
        tasks: ``None`` for a single-task model; a multi-task model's tasks, in order:
            its ``"task_cond"`` is the task's own conditioning followed by a one-hot of
            the task's index here (``task_cond_dim`` counts both), which
            :func:`~torchrl_wamopd.transforms.make_wam_env` appends
            (:class:`~torchrl_wamopd.transforms.TaskIdentity`).

    Examples:
        >>> WAMConfig(num_blocks=1, width=32, num_heads=2).latent_shape
        (8, 8, 8)
    """

    num_blocks: int = 4
    width: int = 128
    num_heads: int = 4
    history: int = 4
    chunk: int = 8
    action_dim: int = 8
    latent_channels: int = 8
    latent_size: int = 8
    plan_frames: int = 1
    proprio_dim: int = 18
    task_cond_dim: int = 3
    patch_size: int = 2
    mlp_ratio: float = 4.0
    history_actions: bool = True
    plan_residual: bool = False
    tasks: tuple[str, ...] | None = None

    def __post_init__(self):
        from torchrl_wamopd.utils.checks import check_bool, check_float, check_int, check_tasks

        for name in ("num_blocks", "width", "num_heads", "history", "chunk", "action_dim",
                     "latent_channels", "latent_size", "plan_frames", "patch_size"):  # fmt: skip
            setattr(self, name, check_int(getattr(self, name), f"WAMConfig.{name}", low=1))
        for name in ("proprio_dim", "task_cond_dim"):
            setattr(self, name, check_int(getattr(self, name), f"WAMConfig.{name}", low=0))
        self.mlp_ratio = check_float(self.mlp_ratio, "WAMConfig.mlp_ratio", low=0.0, low_open=True)
        for name in ("history_actions", "plan_residual"):
            check_bool(getattr(self, name), f"WAMConfig.{name}")
        if self.tasks is not None:
            self.tasks = check_tasks(self.tasks, "WAMConfig.tasks")
            if self.task_cond_dim <= len(self.tasks) - 1:
                raise ValueError(
                    f"WAMConfig.task_cond_dim={self.task_cond_dim} cannot hold the one-hot of "
                    f"{len(self.tasks)} tasks"
                )
        if self.width % self.num_heads:
            raise ValueError(f"width={self.width} is not divisible by num_heads={self.num_heads}")
        if self.latent_size % self.patch_size:
            raise ValueError(
                f"latent_size={self.latent_size} is not divisible by patch_size={self.patch_size}"
            )

    @property
    def latent_shape(self) -> tuple[int, int, int]:
        """``(C, h, w)``."""
        return (self.latent_channels, self.latent_size, self.latent_size)

    @property
    def patches_per_frame(self) -> int:
        """Tokens per latent frame."""
        return (self.latent_size // self.patch_size) ** 2
