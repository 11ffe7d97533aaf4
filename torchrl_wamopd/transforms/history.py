"""WAMHistory: the rolling window of the last K latents and executed chunks, kept in the TensorDict.

Also :func:`build_history_contexts`, which builds the same windows offline from stored
macro-step episodes (the demo buffer of docs/interfaces.md) with training targets.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_wamopd.utils.checks import check_int

__all__ = ["WAMHistory", "build_history_contexts"]


class WAMHistory(Transform):
    """Rolling, reset-aware history window written into the TensorDict.

    After a reset: ``("history", "latents")[:, K-1]`` = the current latent, the rest
    zeros, ``("history", "actions")`` zeros, ``("history", "mask")`` = ``[F, ..., F, T]``.
    After each step the window shifts by one: the new last latent is ``("next",
    "latent")`` and ``actions[:, K-1]`` the chunk just executed (``"action"``, the chunk
    executed before that frame). The previous window is read from the root TensorDict,
    so the transform holds no state: it works with partial resets (``"_reset"``),
    batched envs and collectors, and the policy stays stateless.

    Keyword Args:
        history: K.
        chunk: H.
        action_dim: A.
        latent_shape: ``(C, h, w)``.
        latent_key: the latent observation (default ``"latent"``).
        action_key: the executed chunk (default ``"action"``, ``[*B, H, A]`` or ``[*B, A]``).
        prefix: the sub-TensorDict of the window (default ``"history"``).

    Examples:
        >>> from tensordict import TensorDict
        >>> h = WAMHistory(history=3, chunk=2, action_dim=1, latent_shape=(1, 2, 2))
        >>> td = h._reset(None, TensorDict({"latent": torch.ones(4, 1, 2, 2)}, [4]))
        >>> td["history", "mask"][0].tolist()
        [False, False, True]
    """

    def __init__(
        self,
        *,
        history: int,
        chunk: int,
        action_dim: int,
        latent_shape: tuple[int, int, int],
        latent_key: NestedKey = "latent",
        action_key: NestedKey = "action",
        prefix: str = "history",
    ):
        self.prefix = prefix
        out_keys = [(prefix, "latents"), (prefix, "actions"), (prefix, "mask")]
        super().__init__(in_keys=[latent_key], out_keys=out_keys)
        self.history = check_int(history, "WAMHistory history", low=1)
        self.chunk = check_int(chunk, "WAMHistory chunk", low=1)
        self.action_dim = check_int(action_dim, "WAMHistory action_dim", low=1)
        if isinstance(latent_shape, (str, bytes)) or len(tuple(latent_shape)) != 3:
            raise ValueError(f"WAMHistory latent_shape must be (C, h, w), got {latent_shape!r}")
        self.latent_shape = tuple(
            check_int(s, f"WAMHistory latent_shape[{i}]", low=1) for i, s in enumerate(latent_shape)
        )
        self.latent_key, self.action_key = latent_key, action_key

    @classmethod
    def from_config(cls, config, **kwargs) -> WAMHistory:
        """Build from a :class:`~torchrl_wamopd.models.WAMConfig`."""
        return cls(
            history=config.history,
            chunk=config.chunk,
            action_dim=config.action_dim,
            latent_shape=config.latent_shape,
            **kwargs,
        )

    def _get(self, td, key):
        value = td.get(key, None)
        if value is None:
            raise KeyError(f"WAMHistory needs {key!r}, missing from the TensorDict")
        return value

    def _fresh(self, latent: torch.Tensor):
        lead = latent.shape[:-3]
        k = self.history
        latents = latent.new_zeros((*lead, k, *self.latent_shape))
        latents[..., k - 1, :, :, :] = latent
        actions = latent.new_zeros((*lead, k, self.chunk, self.action_dim))
        mask = torch.zeros((*lead, k), dtype=torch.bool, device=latent.device)
        mask[..., k - 1] = True
        return latents, actions, mask

    def _write(self, td, latents, actions, mask):
        td.set(self.out_keys[0], latents)
        td.set(self.out_keys[1], actions)
        td.set(self.out_keys[2], mask)
        return td

    def _reset(
        self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        latent = self._get(tensordict_reset, self.latent_key)
        latents, actions, mask = self._fresh(latent)
        reset = None if tensordict is None else tensordict.get("_reset", None)
        prev = None if tensordict is None else tensordict.get(self.out_keys[0], None)
        if reset is not None and prev is not None:
            # partial reset: keep the running window of the entries that were not reset
            r = reset.reshape(mask.shape[:-1]).bool()
            latents = torch.where(r[..., None, None, None, None], latents, prev)
            actions = torch.where(
                r[..., None, None, None], actions, self._get(tensordict, self.out_keys[1])
            )
            mask = torch.where(r[..., None], mask, self._get(tensordict, self.out_keys[2]))
        return self._write(tensordict_reset, latents, actions, mask)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        latents = self._get(tensordict, self.out_keys[0])
        actions = self._get(tensordict, self.out_keys[1])
        mask = self._get(tensordict, self.out_keys[2])
        new_latent = self._get(next_tensordict, self.latent_key)
        chunk = self._get(tensordict, self.action_key)
        lead = new_latent.shape[:-3]
        chunk = chunk.reshape(*lead, self.chunk, self.action_dim).to(actions.dtype)
        latents = torch.cat([latents[..., 1:, :, :, :], new_latent.unsqueeze(-4)], dim=-4)
        actions = torch.cat([actions[..., 1:, :, :], chunk.unsqueeze(-3)], dim=-3)
        mask = torch.cat([mask[..., 1:], torch.ones_like(mask[..., :1])], dim=-1)
        return self._write(next_tensordict, latents, actions, mask)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "WAMHistory runs inside an env; for stored episodes use build_history_contexts"
        )

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.latent_key not in observation_spec.keys(True, True):
            raise KeyError(f"WAMHistory: {self.latent_key!r} is not in the observation spec")
        lat = observation_spec[self.latent_key]
        lead, dev, k = lat.shape[:-3], lat.device, self.history
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=(*lead, k, *self.latent_shape), device=dev
        )
        observation_spec[self.out_keys[1]] = Unbounded(
            shape=(*lead, k, self.chunk, self.action_dim), device=dev
        )
        observation_spec[self.out_keys[2]] = Binary(
            n=k, shape=(*lead, k), dtype=torch.bool, device=dev
        )
        return observation_spec


def build_history_contexts(
    data: TensorDictBase,
    *,
    history: int,
    codec=None,
    latent_key: NestedKey = "latent",
    pixels_key: NestedKey = "pixels",
    action_key: NestedKey = "action",
    episode_key: NestedKey = "episode",
    step_key: NestedKey = "macro_step",
    copy_keys: tuple[NestedKey, ...] = (
        "proprio",
        "task_cond",
        "scene_seed",
        "episode",
        "macro_step",
    ),
) -> TensorDict:
    """Training contexts with targets from stored macro-step episodes (the demo format).

    For entry ``i`` (episode ``e``, macro-step ``t``) the window holds the latents of
    macro-steps ``t-K+1 .. t`` of the same episode (mask False where before the start),
    with ``actions[k]`` the chunk executed before frame ``k`` (zeros for the first frame),
    exactly as :class:`WAMHistory` builds it online. Targets: ``("target",
    "video_plan")`` = ``("next", latent)`` ``[N, 1, C, h, w]`` (F = 1) and ``("target",
    "action_chunk")`` = the executed ``"action"`` ``[N, H, A]`` (env units).

    Args:
        data: ``[N]`` macro-step entries with ``latent_key`` and ``("next", latent_key)``
            (or pixels and a ``codec`` to encode them), ``action_key``, ``episode_key``,
            ``step_key``.

    Keyword Args:
        history: K.
        codec: a frozen :class:`~torchrl_wamopd.models.FrameAutoencoder`, used when the
            latents are absent.
        copy_keys: root keys copied into the contexts when present.

    Examples:
        >>> data = TensorDict({"latent": torch.arange(3.0).view(3, 1, 1, 1),
        ...     ("next", "latent"): torch.arange(1.0, 4.0).view(3, 1, 1, 1),
        ...     "action": torch.arange(3.0).view(3, 1, 1), "episode": torch.zeros(3, dtype=torch.long),
        ...     "macro_step": torch.arange(3)}, [3])
        >>> ctx = build_history_contexts(data, history=2)
        >>> ctx["history", "mask"].tolist(), ctx["history", "actions"][2].flatten().tolist()
        ([[False, True], [True, True], [True, True]], [0.0, 1.0])
    """
    if data.ndim != 1:
        data = data.reshape(-1)
    next_latent_key = ("next", *((latent_key,) if isinstance(latent_key, str) else latent_key))
    next_pixels_key = ("next", *((pixels_key,) if isinstance(pixels_key, str) else pixels_key))
    if data.get(latent_key, None) is None or data.get(next_latent_key, None) is None:
        if codec is None:
            raise KeyError(
                f"build_history_contexts needs {latent_key!r} and {next_latent_key!r}, or "
                f"{pixels_key!r} / {next_pixels_key!r} with a codec"
            )
        from torchrl_wamopd.transforms.encode_frames import EncodeFrames

        data = EncodeFrames(
            codec, in_keys=[pixels_key, next_pixels_key], out_keys=[latent_key, next_latent_key]
        )(data.clone(False))
    for key in (latent_key, next_latent_key, action_key, episode_key, step_key):
        if data.get(key, None) is None:
            raise KeyError(f"build_history_contexts needs {key!r}, missing from the data")
    latent = data.get(latent_key).float()
    action = data.get(action_key).float()
    if action.ndim == 2:
        action = action.unsqueeze(1)
    n, k = latent.shape[0], int(history)
    episode = data.get(episode_key).reshape(n).tolist()
    step = data.get(step_key).reshape(n).tolist()
    index = {(e, s): i for i, (e, s) in enumerate(zip(episode, step))}
    if len(index) != n:
        raise ValueError("duplicate (episode, macro_step) entries in the data")
    frame_idx = torch.full((n, k), -1, dtype=torch.long)
    prev_idx = torch.full((n, k), -1, dtype=torch.long)
    for i, (e, s) in enumerate(zip(episode, step)):
        for j in range(k):
            src = index.get((e, s - (k - 1 - j)))
            if src is not None:
                frame_idx[i, j] = src
                prev_idx[i, j] = index.get((e, s - (k - 1 - j) - 1), -1)
    mask = frame_idx >= 0
    latents = torch.where(mask[..., None, None, None], latent[frame_idx.clamp_min(0)], 0.0)
    has_prev = prev_idx >= 0
    actions = torch.where(has_prev[..., None, None], action[prev_idx.clamp_min(0)], 0.0)
    out = TensorDict(
        {
            "history": {"latents": latents, "actions": actions, "mask": mask},
            "target": {
                "video_plan": data.get(next_latent_key).float().unsqueeze(1),
                "action_chunk": action,
            },
        },
        batch_size=[n],
    )
    for key in copy_keys:
        value = data.get(key, None)
        if value is not None:
            out.set(key, value)
    return out
