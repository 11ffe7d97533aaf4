"""torchrl_wamopd.models: tensor-only networks (frame codec, shared world-action transformer)."""

from torchrl_wamopd.models.codec import CodecConfig, FrameAutoencoder, fit_frame_autoencoder
from torchrl_wamopd.models.transformer import WAMConfig, WorldActionTransformer

__all__ = [
    "CodecConfig",
    "FrameAutoencoder",
    "WAMConfig",
    "WorldActionTransformer",
    "fit_frame_autoencoder",
]
