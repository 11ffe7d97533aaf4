"""EncodeFrames: uint8 pixels -> normalised codec latents, in an env or on a replay buffer."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_wamopd.models.codec import FrameAutoencoder
from torchrl_wamopd.utils.checks import check_int

__all__ = ["EncodeFrames"]


class EncodeFrames(Transform):
    """Encode ``"pixels"`` ``[*B, S, S, 3]`` uint8 into ``"latent"`` ``[*B, C, h, w]`` (frozen codec).

    In a :class:`~torchrl.envs.TransformedEnv` it runs on reset and step observations
    and declares the latent in the observation spec; appended to a replay buffer
    (``rb.append_transform(EncodeFrames(codec, in_keys=["pixels", ("next", "pixels")],
    out_keys=["latent", ("next", "latent")]))``) it encodes sampled batches. The pixels
    are kept. The codec runs without gradients and in chunks of ``batch_size`` frames.

    Args:
        codec: a fitted, frozen :class:`~torchrl_wamopd.models.FrameAutoencoder`.

    Keyword Args:
        in_keys: pixel keys (default ``["pixels"]``).
        out_keys: latent keys (default ``["latent"]``).
        batch_size: frames per codec call.

    Examples:
        >>> from tensordict import TensorDict
        >>> codec = FrameAutoencoder(image_size=16, latent_channels=2, latent_size=4, hidden=4)
        >>> t = EncodeFrames(codec)
        >>> t(TensorDict({"pixels": torch.zeros(3, 16, 16, 3, dtype=torch.uint8)}, [3]))["latent"].shape
        torch.Size([3, 2, 4, 4])
    """

    def __init__(
        self,
        codec: FrameAutoencoder,
        *,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        batch_size: int = 256,
    ):
        in_keys = list(in_keys) if in_keys is not None else ["pixels"]
        out_keys = list(out_keys) if out_keys is not None else ["latent"]
        if len(in_keys) != len(out_keys):
            raise ValueError(f"in_keys {in_keys} and out_keys {out_keys} must have the same length")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        if not isinstance(codec, FrameAutoencoder):
            raise TypeError(f"codec must be a FrameAutoencoder, got {type(codec)}")
        self.codec = codec.freeze()
        self.chunk = check_int(batch_size, "EncodeFrames batch_size", low=1)

    @torch.no_grad()
    def _apply_transform(self, pixels: torch.Tensor) -> torch.Tensor:
        try:
            return self._encode(pixels)
        except (TypeError, ValueError) as err:  # name the keys: the codec only sees frames
            raise type(err)(f"EncodeFrames {self.in_keys}: {err}") from err

    def _encode(self, pixels: torch.Tensor) -> torch.Tensor:
        lead = pixels.shape[:-3]
        flat = pixels.reshape(-1, *pixels.shape[-3:])
        out = [
            self.codec.encode(flat[i : i + self.chunk]) for i in range(0, flat.shape[0], self.chunk)
        ]
        z = (
            torch.cat(out)
            if out
            else flat.new_zeros((0, *self.codec.config.latent_shape), dtype=torch.float32)
        )
        return z.reshape(*lead, *z.shape[1:])

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = self.codec.config.latent_shape
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            if in_key not in observation_spec.keys(True, True):
                raise KeyError(f"EncodeFrames: {in_key!r} is not in the observation spec")
            pix = observation_spec[in_key]
            observation_spec[out_key] = Unbounded(
                shape=(*pix.shape[:-3], *shape), dtype=torch.float32, device=pix.device
            )
        return observation_spec
