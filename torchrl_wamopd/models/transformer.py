"""The shared World Action Transformer (a CPU-sized mirror of LingBot-VA / Flash-WAM).

One stack of ``num_blocks`` transformer blocks is shared by the video and the action
modality. Each modality has its own input embedder, timestep embedder (which emits the
AdaLN shift / scale / gate of every block) and output head; the blocks themselves hold
only the attention ``q``/``k``/``v``/``o`` and MLP ``fc1``/``fc2`` Linears, which is
exactly the scope JointLoRA adapts.

Token order, by temporal *slot* (paper eq. factorization, DESIGN §3)::

    slot 0          proprio token, task-conditioning token       (clean context)
    slot 2k+1       tokens of the chunk executed before frame k  (clean history, k < K)
    slot 2k+2       patch tokens of history latent k             (clean history)
    slot 2K+1       plan tokens (noisy while planning, clean sigma=0 while acting)
    slot 2K+2       noisy action tokens of the current chunk

A query at slot ``s`` attends to valid keys at slots ``<= s``: clean history is causal,
plan tokens see the whole clean history (and each other), action tokens see the clean
history and the plan tokens of their chunk; nothing clean ever sees a noisy token, and
history entries whose mask is False are never attended. All inputs are in model
(normalised) space. Tensor-only: no TensorDict here.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from torchrl_wamopd.models.wam_config import WAMConfig

__all__ = ["WAMConfig", "WorldActionTransformer"]

_WEIGHTS = "model.safetensors"
_CONFIG = "config.json"


def timestep_embedding(sigma: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding ``[B, dim]`` of noise levels ``sigma`` ``[B]`` in ``[0, 1]``."""
    half = dim // 2
    freqs = torch.exp(
        -math.log(10000.0) * torch.arange(half, device=sigma.device, dtype=torch.float32) / half
    )
    args = (sigma.float() * 1000.0)[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TimestepEmbedder(nn.Module):
    """Per-modality sigma embedding emitting the AdaLN modulation of every shared block."""

    def __init__(self, width: int, num_blocks: int):
        super().__init__()
        self.width, self.num_blocks = width, num_blocks
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, num_blocks * 6 * width))

    def forward(self, sigma: torch.Tensor) -> torch.Tensor:
        """``[B] -> [B, num_blocks, 6, width]`` (shift, scale, gate for attention and MLP)."""
        emb = self.mlp(timestep_embedding(sigma, self.width))
        return self.modulation(emb).view(-1, self.num_blocks, 6, self.width)


class Attention(nn.Module):
    """Multi-head attention with explicit ``q``/``k``/``v``/``o`` Linears (LoRA targets)."""

    def __init__(self, width: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.q = nn.Linear(width, width)
        self.k = nn.Linear(width, width)
        self.v = nn.Linear(width, width)
        self.o = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        h = self.num_heads

        def split(t):
            return t.view(b, n, h, d // h).transpose(1, 2)

        out = F.scaled_dot_product_attention(
            split(self.q(x)), split(self.k(x)), split(self.v(x)), attn_mask=mask
        )
        return self.o(out.transpose(1, 2).reshape(b, n, d))


class MLP(nn.Module):
    """Two-layer GELU MLP with ``fc1`` / ``fc2`` Linears (LoRA targets)."""

    def __init__(self, width: int, ratio: float):
        super().__init__()
        hidden = int(width * ratio)
        self.fc1 = nn.Linear(width, hidden)
        self.fc2 = nn.Linear(hidden, width)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class SharedBlock(nn.Module):
    """Pre-norm transformer block with per-token AdaLN modulation supplied from outside."""

    def __init__(self, width: int, num_heads: int, mlp_ratio: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(width, num_heads)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.mlp = MLP(width, mlp_ratio)

    def forward(self, x: torch.Tensor, mod: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        shift1, scale1, gate1, shift2, scale2, gate2 = mod.unbind(-2)
        x = x + gate1 * self.attn(self.norm1(x) * (1 + scale1) + shift1, mask)
        return x + gate2 * self.mlp(self.norm2(x) * (1 + scale2) + shift2)


class WorldActionTransformer(nn.Module):
    """Shared-block transformer predicting video and action flow-matching velocities.

    Args:
        config: a :class:`WAMConfig`; keyword overrides are also accepted.

    Examples:
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> net = WorldActionTransformer(cfg)
        >>> B = 2
        >>> ctx = dict(hist_latents=torch.randn(B, 2, 2, 4, 4), hist_actions=torch.randn(B, 2, 2, 3),
        ...            hist_mask=torch.ones(B, 2, dtype=torch.bool), proprio=torch.randn(B, 4),
        ...            task_cond=torch.randn(B, 3))
        >>> net.video_velocity(**ctx, x_video=torch.randn(B, 1, 2, 4, 4), sigma=torch.ones(B)).shape
        torch.Size([2, 1, 2, 4, 4])
        >>> net.action_velocity(**ctx, plan=torch.randn(B, 1, 2, 4, 4), x_action=torch.randn(B, 2, 3),
        ...                     sigma=torch.ones(B)).shape
        torch.Size([2, 2, 3])
    """

    def __init__(self, config: WAMConfig | None = None, **overrides):
        super().__init__()
        config = config if config is not None else WAMConfig()
        if overrides:
            config = WAMConfig(**{**asdict(config), **overrides})
        self.config = c = config
        d, p = c.width, c.patch_size
        patch_dim = c.latent_channels * p * p
        # modality-specific input embedders
        self.video_embed = nn.Linear(patch_dim, d)
        self.action_embed = nn.Linear(c.action_dim, d)
        self.proprio_embed = nn.Linear(c.proprio_dim, d) if c.proprio_dim > 0 else None
        self.task_embed = nn.Linear(c.task_cond_dim, d) if c.task_cond_dim > 0 else None
        self.patch_pos = nn.Parameter(torch.randn(c.patches_per_frame, d) * 0.02)
        self.plan_frame_pos = nn.Parameter(torch.randn(c.plan_frames, d) * 0.02)
        self.action_pos = nn.Parameter(torch.randn(c.chunk, d) * 0.02)
        self.slot_embed = nn.Parameter(torch.randn(2 * c.history + 3, d) * 0.02)
        self.context_pos = nn.Parameter(torch.randn(2, d) * 0.02)
        # modality-specific timestep embedders (AdaLN)
        self.video_time = TimestepEmbedder(d, c.num_blocks)
        self.action_time = TimestepEmbedder(d, c.num_blocks)
        # the shared blocks
        self.blocks = nn.ModuleList(
            [SharedBlock(d, c.num_heads, c.mlp_ratio) for _ in range(c.num_blocks)]
        )
        # modality-specific output heads
        self.video_head = nn.Sequential(
            nn.LayerNorm(d, elementwise_affine=False, eps=1e-6), nn.Linear(d, patch_dim)
        )
        self.action_head = nn.Sequential(
            nn.LayerNorm(d, elementwise_affine=False, eps=1e-6), nn.Linear(d, c.action_dim)
        )
        if c.plan_residual:
            # start as the copy-latest-frame world model; training adds the motion
            nn.init.zeros_(self.video_head[1].weight)
            nn.init.zeros_(self.video_head[1].bias)

    # -- token helpers ------------------------------------------------------------------
    def _patchify(self, z: torch.Tensor) -> torch.Tensor:
        """``[B, T, C, h, w] -> [B, T, n_patches, C*p*p]``."""
        b, t, ch, hh, ww = z.shape
        p = self.config.patch_size
        z = z.reshape(b, t, ch, hh // p, p, ww // p, p).permute(0, 1, 3, 5, 2, 4, 6)
        return z.reshape(b, t, (hh // p) * (ww // p), ch * p * p)

    def _unpatchify(self, tokens: torch.Tensor) -> torch.Tensor:
        """``[B, T, n_patches, C*p*p] -> [B, T, C, h, w]``."""
        c = self.config
        b, t = tokens.shape[:2]
        g, p = c.latent_size // c.patch_size, c.patch_size
        z = tokens.reshape(b, t, g, g, c.latent_channels, p, p).permute(0, 1, 4, 2, 5, 3, 6)
        return z.reshape(b, t, c.latent_channels, c.latent_size, c.latent_size)

    def _check(self, name: str, x: torch.Tensor, shape: tuple[int, ...]) -> None:
        if tuple(x.shape[1:]) != tuple(shape):
            raise ValueError(
                f"{name} must be [B, {', '.join(map(str, shape))}], got {tuple(x.shape)}"
            )

    def _clean_context(self, hist_latents, hist_actions, hist_mask, proprio, task_cond):
        """Tokens, slots, validity and modulation-group ids of the clean context + history."""
        c = self.config
        b, k = hist_mask.shape[0], c.history
        self._check("hist_latents", hist_latents, (k, *c.latent_shape))
        self._check("hist_actions", hist_actions, (k, c.chunk, c.action_dim))
        self._check("hist_mask", hist_mask, (k,))
        dev = hist_latents.device
        tokens, slots, valid, groups = [], [], [], []
        ones = torch.ones(b, 1, dtype=torch.bool, device=dev)
        if self.proprio_embed is not None:
            self._check("proprio", proprio, (c.proprio_dim,))
            tokens.append((self.proprio_embed(proprio) + self.context_pos[0])[:, None])
            slots.append(torch.zeros(1, dtype=torch.long))
            valid.append(ones)
            groups.append(torch.ones(1, dtype=torch.long))
        if self.task_embed is not None:
            self._check("task_cond", task_cond, (c.task_cond_dim,))
            tokens.append((self.task_embed(task_cond) + self.context_pos[1])[:, None])
            slots.append(torch.zeros(1, dtype=torch.long))
            valid.append(ones)
            groups.append(torch.ones(1, dtype=torch.long))
        act_tok = self.action_embed(hist_actions) + self.action_pos  # [B, K, H, D]
        vid_tok = self.video_embed(self._patchify(hist_latents)) + self.patch_pos  # [B,K,n,D]
        n = c.patches_per_frame
        for i in range(k):
            act_slot, vid_slot = 2 * i + 1, 2 * i + 2
            tokens += [
                act_tok[:, i] + self.slot_embed[act_slot],
                vid_tok[:, i] + self.slot_embed[vid_slot],
            ]
            slots += [torch.full((c.chunk,), act_slot), torch.full((n,), vid_slot)]
            m = hist_mask[:, i : i + 1].bool()
            am = m if c.history_actions else torch.zeros_like(m)
            valid += [am.expand(b, c.chunk), m.expand(b, n)]
            # group 1 = action embedder at sigma 0, group 0 = video embedder at sigma 0
            groups += [torch.ones(c.chunk, dtype=torch.long), torch.zeros(n, dtype=torch.long)]
        return tokens, slots, valid, groups

    def _plan_tokens(self, x_video: torch.Tensor) -> torch.Tensor:
        c = self.config
        self._check("video", x_video, (c.plan_frames, *c.latent_shape))
        tok = self.video_embed(self._patchify(x_video)) + self.patch_pos
        tok = tok + self.plan_frame_pos[None, :, None] + self.slot_embed[2 * c.history + 1]
        return tok.reshape(x_video.shape[0], -1, c.width)

    def _run(self, tokens, slots, valid, groups, mods) -> torch.Tensor:
        """Run the shared blocks. ``mods``: per-group modulation ``[B, G, N, 6, D]``."""
        x = torch.cat(tokens, dim=1)
        dev = x.device
        slot = torch.cat(slots).to(dev)
        key_valid = torch.cat(valid, dim=1)
        group = torch.cat(groups).to(dev)
        length = x.shape[1]
        allowed = (slot[None, :] <= slot[:, None])[None] & key_valid[:, None, :]
        allowed = allowed | torch.eye(length, dtype=torch.bool, device=dev)[None]
        mask = allowed[:, None]  # [B, 1, L, L]
        tok_mod = mods[:, group]  # [B, L, N, 6, D]
        for i, block in enumerate(self.blocks):
            x = block(x, tok_mod[:, :, i], mask)
        return x

    # -- public API -----------------------------------------------------------------------
    def video_head_output(
        self,
        *,
        hist_latents: torch.Tensor,
        hist_actions: torch.Tensor,
        hist_mask: torch.Tensor,
        proprio: torch.Tensor | None,
        task_cond: torch.Tensor | None,
        x_video: torch.Tensor,
        sigma: torch.Tensor,
    ) -> torch.Tensor:
        """Raw video head output ``[B, F, C, h, w]``: a velocity, or (``plan_residual``) x0.

        Arguments as in :meth:`video_velocity`.
        """
        c = self.config
        b = x_video.shape[0]
        tokens, slots, valid, groups = self._clean_context(
            hist_latents, hist_actions, hist_mask, proprio, task_cond
        )
        nplan = c.plan_frames * c.patches_per_frame
        tokens.append(self._plan_tokens(x_video))
        slots.append(torch.full((nplan,), 2 * c.history + 1))
        valid.append(torch.ones(b, nplan, dtype=torch.bool, device=x_video.device))
        groups.append(torch.full((nplan,), 2, dtype=torch.long))
        zeros = torch.zeros(b, device=x_video.device)
        mods = torch.stack(
            [self.video_time(zeros), self.action_time(zeros), self.video_time(sigma.reshape(b))], 1
        )
        x = self._run(tokens, slots, valid, groups, mods)
        out = self.video_head(x[:, -nplan:]).view(b, c.plan_frames, c.patches_per_frame, -1)
        return self._unpatchify(out)

    def video_velocity(self, *, x_video: torch.Tensor, sigma: torch.Tensor, **context):
        """Video velocity ``v_vid(x_sigma, sigma, h)`` ``[B, F, C, h, w]`` (paper eq. cfm).

        With ``plan_residual`` the head predicts the clean endpoint ``x0`` and the
        velocity is derived, ``v = (x_sigma - x0) / sigma`` (sigma floored at 1e-4).

        Args:
            hist_latents: ``[B, K, C, h, w]`` normalised history latents.
            hist_actions: ``[B, K, H, A]`` normalised executed chunks.
            hist_mask: ``[B, K]`` bool validity.
            proprio: ``[B, P]`` normalised proprioception.
            task_cond: ``[B, G]`` task conditioning.
            x_video: ``[B, F, C, h, w]`` noisy plan at level ``sigma`` (in residual
                space when ``plan_residual``).
            sigma: ``[B]`` noise levels in ``[0, 1]``.
        """
        out = self.video_head_output(x_video=x_video, sigma=sigma, **context)
        if not self.config.plan_residual:
            return out
        s = sigma.reshape(-1, *([1] * (x_video.ndim - 1))).clamp_min(1e-4)
        return (x_video - out) / s

    def video_clean(self, *, x_video: torch.Tensor, sigma: torch.Tensor, **context):
        """Clean-endpoint estimate ``x0 = x_sigma - sigma v`` (the head itself when residual)."""
        out = self.video_head_output(x_video=x_video, sigma=sigma, **context)
        if self.config.plan_residual:
            return out
        return x_video - sigma.reshape(-1, *([1] * (x_video.ndim - 1))) * out

    def action_velocity(
        self,
        *,
        hist_latents: torch.Tensor,
        hist_actions: torch.Tensor,
        hist_mask: torch.Tensor,
        proprio: torch.Tensor | None,
        task_cond: torch.Tensor | None,
        plan: torch.Tensor,
        x_action: torch.Tensor,
        sigma: torch.Tensor,
        hide_proprio: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Action velocity ``v_act(x_sigma, sigma, h, z)`` ``[B, H, A]`` (paper eq. cfm).

        ``plan`` ``[B, F, C, h, w]`` enters as clean (sigma = 0) plan tokens of the current
        chunk; ``x_action`` ``[B, H, A]`` is the noisy normalised chunk. ``hide_proprio``
        ``[B]`` bool (training only) masks the proprio token out of this pass for those
        contexts, so their chunk must be read from the frames and the plan. Other
        arguments as in :meth:`video_velocity`.
        """
        c = self.config
        b = x_action.shape[0]
        self._check("x_action", x_action, (c.chunk, c.action_dim))
        tokens, slots, valid, groups = self._clean_context(
            hist_latents, hist_actions, hist_mask, proprio, task_cond
        )
        if hide_proprio is not None and self.proprio_embed is not None:
            valid[0] = ~hide_proprio.reshape(b, 1).to(valid[0].device)
        nplan = c.plan_frames * c.patches_per_frame
        dev = x_action.device
        tokens.append(self._plan_tokens(plan))
        slots.append(torch.full((nplan,), 2 * c.history + 1))
        valid.append(torch.ones(b, nplan, dtype=torch.bool, device=dev))
        groups.append(torch.zeros(nplan, dtype=torch.long))
        tokens.append(
            self.action_embed(x_action) + self.action_pos + self.slot_embed[2 * c.history + 2]
        )
        slots.append(torch.full((c.chunk,), 2 * c.history + 2))
        valid.append(torch.ones(b, c.chunk, dtype=torch.bool, device=dev))
        groups.append(torch.full((c.chunk,), 2, dtype=torch.long))
        zeros = torch.zeros(b, device=dev)
        mods = torch.stack(
            [self.video_time(zeros), self.action_time(zeros), self.action_time(sigma.reshape(b))], 1
        )
        x = self._run(tokens, slots, valid, groups, mods)
        return self.action_head(x[:, -c.chunk :])

    def num_parameters(self, *, shared_only: bool = False) -> int:
        """Parameter count (of the shared blocks only when ``shared_only``)."""
        mod = self.blocks if shared_only else self
        return sum(p.numel() for p in mod.parameters())

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``model.safetensors`` and ``config.json``."""
        from torchrl_wamopd.models._checkpoint import save_checkpoint

        return save_checkpoint(
            self, asdict(self.config), directory, weights=_WEIGHTS, config_name=_CONFIG
        )

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> WorldActionTransformer:
        """Load a network written by :meth:`save_pretrained`."""
        from torchrl_wamopd.models._checkpoint import build_config, load_config, load_state

        directory = Path(directory)
        path = directory / _CONFIG
        net = cls(build_config(load_config(path, WAMConfig), WAMConfig, path))
        load_state(net, directory / _WEIGHTS)
        return net
