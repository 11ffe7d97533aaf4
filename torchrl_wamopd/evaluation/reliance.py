"""Which inputs a WAM's actions depend on: action error under input ablations.

A behaviour-cloned policy that sees its own past actions can reach a low offline
error by continuing them ("copycat") while ignoring the image; it then fails in
closed loop. :func:`input_reliance` measures this on held-out (or training)
contexts: it runs the deployment graph (plan, then act on the plan) with fixed noise
and reports the normalised action MSE to the demonstrated chunk when one input is
destroyed -- frames shuffled across the batch, past actions zeroed, proprio
shuffled, the plan replaced by zeros. An input the model uses raises the error when
it is destroyed; an input it ignores leaves the error where it was.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_wamopd.modules.world_action_model import WorldActionModel

__all__ = ["ABLATIONS", "input_reliance"]


ABLATIONS: dict[str, tuple[str, str | None]] = {
    "none": ("none", None),
    "shuffle_frames": ("shuffle", "hist_latents"),
    "zero_past_actions": ("zero", "hist_actions"),
    "shuffle_proprio": ("shuffle", "proprio"),
    "zero_plan": ("zero", "video_plan"),
}
"""Input ablations of :func:`input_reliance`: name -> (operation, :class:`WAMKeys` field).
``"video_plan"`` is edited after planning, before acting; the others before planning."""


@torch.no_grad()
def input_reliance(
    model: WorldActionModel,
    contexts: TensorDictBase,
    *,
    seed: int = 0,
    max_contexts: int | None = 512,
    target_key=("target", "action_chunk"),
) -> dict[str, float]:
    """Normalised action MSE of ``model`` on ``contexts`` under each input ablation.

    Args:
        model: the WAM.
        contexts: ``[N]`` contexts with the model's inputs and ``target_key`` (the
            demo format of :func:`~torchrl_wamopd.transforms.build_history_contexts`).

    Keyword Args:
        seed: seeds the sampler noise (the same for every ablation) and the shuffles.
        max_contexts: use the first ``max_contexts`` contexts (``None``: all).
        target_key: the demonstrated chunk (env units).

    Returns:
        ``{ablation: mse}`` for every name in :data:`ABLATIONS`, in the model's
        normalised action space (1.0 is the error of predicting the mean chunk).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2,
        ...     action_dim=3, latent_channels=2, latent_size=4, proprio_dim=4)
        >>> ctx = TensorDict({("history", "latents"): torch.randn(6, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.randn(6, 2, 2, 3),
        ...     ("history", "mask"): torch.ones(6, 2, dtype=torch.bool),
        ...     "proprio": torch.randn(6, 4), "task_cond": torch.zeros(6, 3),
        ...     ("target", "action_chunk"): torch.randn(6, 2, 3)}, [6])
        >>> r = input_reliance(WorldActionModel(cfg), ctx)
        >>> sorted(r)
        ['none', 'shuffle_frames', 'shuffle_proprio', 'zero_past_actions', 'zero_plan']
    """
    if target_key not in contexts.keys(True):
        raise KeyError(f"input_reliance needs the demonstrated chunk {target_key!r} in contexts")
    ctx = contexts.reshape(-1)
    if max_contexts is not None:
        ctx = ctx[: int(max_contexts)]
    n = ctx.shape[0]
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    shapes = model.noise_shapes
    gen = torch.Generator().manual_seed(seed + 1)
    noise = {key: torch.randn((n, *shape), generator=gen) for key, shape in shapes.items()}
    target = model.normalize_action(ctx.get(target_key).float())
    inputs = [k for k in model.in_keys if k not in shapes]
    out = {}
    for name, (op, field) in ABLATIONS.items():
        td = ctx.select(*inputs).clone()
        key = None if field is None else getattr(model.keys, field)

        def ablate(td=td, op=op, key=key):
            value = td.get(key)
            td.set(key, value[perm] if op == "shuffle" else torch.zeros_like(value))

        if key is not None and field != "video_plan":
            ablate()
        for noise_key, eps in noise.items():
            td.set(noise_key, eps.clone())
        model.plan_video(td)
        if field == "video_plan":
            ablate()
        model.act(td)
        err = (model.normalize_action(td.get(model.keys.action_chunk)) - target) ** 2
        out[name] = round(float(err.mean()), 6)
    return out
