"""The shape of a frame codec (:class:`~torchrl_wamopd.models.codec.FrameAutoencoder`).

Torch-free, so configs that name a codec (a release's) import without torch.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CodecConfig"]


@dataclass
class CodecConfig:
    """Shape of a :class:`~torchrl_wamopd.models.codec.FrameAutoencoder`.

    Attributes:
        image_size: side S of the square RGB input (a power of two).
        latent_channels: C, channels of the latent.
        latent_size: h = w, side of the latent; ``image_size / latent_size`` must be a
            power of two (one stride-2 convolution per halving).
        hidden: channels of the first convolution (doubled after each halving, capped at 4x).
        camera_fov: the field of view (radians) of the camera whose frames the codec
            was fitted on (``None``: the task's own); envs built for the codec
            (:func:`~torchrl_wamopd.transforms.make_wam_env`) render with it.
    """

    image_size: int = 64
    latent_channels: int = 8
    latent_size: int = 8
    hidden: int = 32
    camera_fov: float | None = None

    def __post_init__(self):
        from torchrl_wamopd.utils.checks import check_float, check_int

        for name in ("image_size", "latent_channels", "latent_size", "hidden"):
            setattr(self, name, check_int(getattr(self, name), f"CodecConfig.{name}", low=1))
        if self.camera_fov is not None:
            self.camera_fov = check_float(
                self.camera_fov, "CodecConfig.camera_fov", low=0.0, low_open=True, high=3.2
            )
        ratio = self.image_size // max(self.latent_size, 1)
        if ratio < 1 or ratio * self.latent_size != self.image_size or ratio & (ratio - 1):
            raise ValueError(
                f"image_size / latent_size must be a power of two, got "
                f"image_size={self.image_size}, latent_size={self.latent_size}"
            )

    @property
    def latent_shape(self) -> tuple[int, int, int]:
        """``(C, h, w)``."""
        return (self.latent_channels, self.latent_size, self.latent_size)
