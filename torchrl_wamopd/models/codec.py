"""Frame codec: a small convolutional autoencoder for 64x64 RGB frames.

The codec plays the role of LingBot-VA's video VAE: frames are encoded once,
frozen, and every video quantity of the World Action Model (history latents,
video plans, their noise) lives in its *normalised* latent space. The per-channel
latent mean / std used for that normalisation are buffers, so they travel with
the checkpoint (``save_pretrained`` / ``from_pretrained``).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import torch
from torch import nn

from torchrl_wamopd.models.codec_config import CodecConfig
from torchrl_wamopd.utils.checks import check_tensor

__all__ = ["CodecConfig", "FrameAutoencoder", "fit_frame_autoencoder"]

_WEIGHTS = "codec.safetensors"
_CONFIG = "codec_config.json"


class FrameAutoencoder(nn.Module):
    """Conv encoder / decoder between RGB frames and a normalised ``C x h x w`` latent.

    ``encode`` accepts uint8 frames ``[*B, S, S, 3]`` (the env's ``"pixels"``) or float
    frames ``[*B, 3, S, S]`` in ``[0, 1]`` and returns latents normalised by the stored
    per-channel mean / std; ``decode`` inverts the normalisation and returns float
    frames ``[*B, 3, S, S]`` in ``[0, 1]``.

    Args:
        config: a :class:`CodecConfig`; keyword overrides are also accepted.

    Examples:
        >>> codec = FrameAutoencoder(CodecConfig(image_size=16, latent_channels=4, latent_size=4, hidden=8))
        >>> z = codec.encode(torch.zeros(2, 16, 16, 3, dtype=torch.uint8))
        >>> z.shape, codec.decode(z).shape
        (torch.Size([2, 4, 4, 4]), torch.Size([2, 3, 16, 16]))
    """

    def __init__(self, config: CodecConfig | None = None, **overrides):
        super().__init__()
        config = config if config is not None else CodecConfig()
        if overrides:
            config = CodecConfig(**{**asdict(config), **overrides})
        self.config = config
        n_down = int(math.log2(config.image_size // config.latent_size))
        enc: list[nn.Module] = []
        ch_in, ch = 3, config.hidden
        enc += [nn.Conv2d(ch_in, ch, 3, padding=1), nn.SiLU()]
        for i in range(n_down):
            ch_out = min(config.hidden * 2 ** (i + 1), config.hidden * 4)
            enc += [nn.Conv2d(ch, ch_out, 4, stride=2, padding=1), nn.SiLU()]
            ch = ch_out
        enc += [nn.Conv2d(ch, config.latent_channels, 3, padding=1)]
        self.encoder = nn.Sequential(*enc)
        dec: list[nn.Module] = [nn.Conv2d(config.latent_channels, ch, 3, padding=1), nn.SiLU()]
        for i in reversed(range(n_down)):
            ch_out = min(config.hidden * 2**i, config.hidden * 4)
            dec += [nn.ConvTranspose2d(ch, ch_out, 4, stride=2, padding=1), nn.SiLU()]
            ch = ch_out
        dec += [nn.Conv2d(ch, 3, 3, padding=1)]
        self.decoder = nn.Sequential(*dec)
        self.register_buffer("latent_mean", torch.zeros(config.latent_channels))
        self.register_buffer("latent_std", torch.ones(config.latent_channels))

    # -- pixels <-> float images ------------------------------------------------------
    def _to_float_images(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Size]:
        s = self.config.image_size
        if frames.dtype == torch.uint8:
            if frames.shape[-3:] != (s, s, 3):
                raise ValueError(
                    f"uint8 frames must be [*B, {s}, {s}, 3], got {tuple(frames.shape)}"
                )
            x = frames.movedim(-1, -3).float() / 255.0
        else:
            if frames.shape[-3:] != (3, s, s):
                raise ValueError(
                    f"float frames must be [*B, 3, {s}, {s}], got {tuple(frames.shape)}"
                )
            check_tensor(frames, "float frames", kind="float", finite=True)
            x = frames.float()
        batch = x.shape[:-3]
        return x.reshape(-1, 3, s, s), batch

    def _stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.latent_mean.view(-1, 1, 1), self.latent_std.view(-1, 1, 1)

    def encode_raw(self, frames: torch.Tensor) -> torch.Tensor:
        """Un-normalised latents ``[*B, C, h, w]`` of ``frames``."""
        x, batch = self._to_float_images(frames)
        z = self.encoder(x * 2.0 - 1.0)
        return z.reshape(*batch, *z.shape[1:])

    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        """Normalised latents ``[*B, C, h, w]`` of uint8 ``[*B,S,S,3]`` or float ``[*B,3,S,S]`` frames."""
        mean, std = self._stats()
        return (self.encode_raw(frames) - mean) / std

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """Float frames ``[*B, 3, S, S]`` in ``[0, 1]`` from normalised latents ``[*B, C, h, w]``."""
        if tuple(latents.shape[-3:]) != self.config.latent_shape:
            raise ValueError(
                f"latents must be [*B, {self.config.latent_shape}], got {tuple(latents.shape)}"
            )
        mean, std = self._stats()
        batch = latents.shape[:-3]
        z = (latents * std + mean).reshape(-1, *self.config.latent_shape)
        x = (self.decoder(z).clamp(-1.0, 1.0) + 1.0) / 2.0
        return x.reshape(*batch, *x.shape[1:])

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """Reconstruction ``[*B, 3, S, S]`` (used for fitting)."""
        x, batch = self._to_float_images(frames)
        rec = self.decoder(self.encoder(x * 2.0 - 1.0))
        return ((rec + 1.0) / 2.0).reshape(*batch, *rec.shape[1:])

    def freeze(self) -> FrameAutoencoder:
        """Turn off gradients and switch to eval mode; returns ``self``."""
        self.requires_grad_(False)
        return self.eval()

    # -- checkpoints ---------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``codec.safetensors`` (weights + latent stats) and ``codec_config.json``."""
        from torchrl_wamopd.models._checkpoint import save_checkpoint

        return save_checkpoint(
            self, asdict(self.config), directory, weights=_WEIGHTS, config_name=_CONFIG
        )

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> FrameAutoencoder:
        """Load a codec written by :meth:`save_pretrained` (frozen, eval mode)."""
        from torchrl_wamopd.models._checkpoint import build_config, load_config, load_state

        directory = Path(directory)
        path = directory / _CONFIG
        config = build_config(load_config(path, CodecConfig), CodecConfig, path)
        codec = cls(config)
        load_state(codec, directory / _WEIGHTS)
        return codec.freeze()


def fit_frame_autoencoder(
    codec: FrameAutoencoder,
    frames: torch.Tensor,
    *,
    epochs: int = 10,
    batch_size: int = 64,
    lr: float = 1e-3,
    foreground_weight: float = 0.0,
    generator: torch.Generator | None = None,
    progress: bool = True,
) -> list[float]:
    """Fit ``codec`` on demonstration frames by pixel MSE, set its latent stats, freeze it.

    Small objects (a 4 cm cube covers about 3x3 pixels of a 64x64 frame) hardly move
    a plain MSE, and a plain-MSE codec erases them. ``foreground_weight`` > 0 weights
    each pixel by ``1 + foreground_weight * m``, where ``m`` in ``[0, 1]`` is how far
    the pixel is from the per-pixel median frame of ``frames`` (the static
    background), saturating at a mean absolute difference of 0.1.

    Args:
        codec: the autoencoder to train (in place).
        frames: uint8 ``[N, S, S, 3]`` (e.g. the ``"pixels"`` of a demo buffer) or float
            ``[N, 3, S, S]``.

    Keyword Args:
        epochs: passes over ``frames``.
        batch_size: minibatch size.
        lr: Adam learning rate.
        foreground_weight: extra weight on pixels that differ from the median frame.
        generator: controls the shuffling.
        progress: show a tqdm progress bar.

    Returns:
        the per-epoch mean reconstruction loss.

    Examples:
        >>> codec = FrameAutoencoder(image_size=16, latent_channels=2, latent_size=4, hidden=4)
        >>> frames = torch.randint(0, 255, (8, 16, 16, 3), dtype=torch.uint8)
        >>> losses = fit_frame_autoencoder(codec, frames, epochs=1, batch_size=4, progress=False)
        >>> len(losses), codec.latent_std.shape
        (1, torch.Size([2]))
    """
    from tqdm.auto import tqdm

    if frames.ndim != 4 or frames.shape[0] == 0:
        raise ValueError(
            f"frames must be a non-empty [N, S, S, 3] batch, got {tuple(frames.shape)}"
        )
    codec.requires_grad_(True).train()
    params = list(codec.encoder.parameters()) + list(codec.decoder.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    n = frames.shape[0]
    background = None
    if foreground_weight > 0:
        sample = frames[torch.randperm(n, generator=generator)[:512]]
        background = codec._to_float_images(sample)[0].median(dim=0).values
    history: list[float] = []
    bar = tqdm(range(epochs), desc="fit codec", disable=not progress)
    for _ in bar:
        perm = torch.randperm(n, generator=generator)
        total, count = 0.0, 0
        for start in range(0, n, batch_size):
            batch = frames[perm[start : start + batch_size]]
            target, _ = codec._to_float_images(batch)
            err = (codec(batch).reshape_as(target) - target) ** 2
            if background is not None:
                fg = ((target - background).abs().mean(dim=-3, keepdim=True) / 0.1).clamp(max=1)
                err = err * (1 + foreground_weight * fg)
            loss = torch.mean(err)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * batch.shape[0]
            count += batch.shape[0]
        history.append(total / count)
        bar.set_postfix(mse=history[-1])
    with torch.no_grad():
        raw = torch.cat(
            [codec.encode_raw(frames[i : i + batch_size]) for i in range(0, n, batch_size)]
        )
        codec.latent_mean.copy_(raw.mean(dim=(0, 2, 3)))
        codec.latent_std.copy_(raw.std(dim=(0, 2, 3)).clamp_min(1e-4))
    codec.freeze()
    return history
