"""torchrl_wamopd.models: tensor-only networks (frame codec, shared world-action transformer).

Names load on first use (:func:`~torchrl_wamopd.utils.lazy.lazy_exports`): the two
config dataclasses live in torch-free modules, so release configs import without torch.
"""

from torchrl_wamopd.utils.lazy import lazy_exports

lazy_exports(
    __name__,
    {
        "torchrl_wamopd.models.codec_config": ("CodecConfig",),
        "torchrl_wamopd.models.codec": ("FrameAutoencoder", "fit_frame_autoencoder"),
        "torchrl_wamopd.models.wam_config": ("WAMConfig",),
        "torchrl_wamopd.models.transformer": ("WorldActionTransformer",),
    },
)

__all__ = [
    "CodecConfig",
    "FrameAutoencoder",
    "WAMConfig",
    "WorldActionTransformer",
    "fit_frame_autoencoder",
]
