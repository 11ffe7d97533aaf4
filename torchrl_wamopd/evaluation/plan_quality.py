"""Is the WAM video-first? Plan quality on closed-loop roll-outs, and the actions' plan reliance.

A world-action model earns the name only if (a) its video plan predicts the future
better than copying the latest frame does, and (b) its action decoder reads the plan.
:func:`plan_quality` measures (a) on the model's own closed-loop roll-outs (the
contexts it meets when it acts), :func:`plan_reliance` measures (b) on stored contexts
that hold the real future latent (demo contexts, or labelled roll-outs).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_wamopd.modules.world_action_model import WorldActionModel

__all__ = [
    "PlanRecorder",
    "plan_metrics",
    "plan_quality",
    "plan_reliance",
    "recorded_diagnostics",
]


class PlanRecorder:
    """``on_step`` hook of :func:`~torchrl_wamopd.evaluation.paired_evaluate` keeping plans.

    Per macro-step of the policy named ``policy`` it keeps the plan ``[F, C, h, w]``,
    the latest history latent (the copy baseline) and the real latent after the chunk.

    Args:
        policy: the evaluated policy's name.

    Keyword Args:
        plan_key / history_key / next_key: where the step TensorDict holds them.
        context_keys: also keep these input entries of every step, with the real
            next latent as ``("target", "video_plan")`` ``[1, C, h, w]``, for
            :func:`plan_reliance` on the roll-out's own contexts (:meth:`contexts`).

    Examples:
        >>> from tensordict import TensorDict
        >>> rec = PlanRecorder("teacher")
        >>> td = TensorDict({"video_plan": torch.zeros(1, 1, 2, 4, 4),
        ...     ("history", "latents"): torch.ones(1, 3, 2, 4, 4),
        ...     ("next", "latent"): torch.ones(1, 2, 4, 4)}, [1])
        >>> rec(task="T", seed=0, bank=0, policy="teacher", macro_step=0, td=td)
        >>> plan, copy, real = rec.tensors()
        >>> plan.shape, float(((plan[:, 0] - real) ** 2).mean()), float(((copy - real) ** 2).mean())
        (torch.Size([1, 1, 2, 4, 4]), 1.0, 0.0)
    """

    def __init__(
        self,
        policy: str,
        *,
        plan_key: Any = "video_plan",
        history_key: Any = ("history", "latents"),
        next_key: Any = ("next", "latent"),
        context_keys: Sequence[Any] | None = None,
    ):
        self.policy = policy
        self.plan_key, self.history_key, self.next_key = plan_key, history_key, next_key
        self.context_keys = None if context_keys is None else list(context_keys)
        self._contexts: list[TensorDictBase] = []
        self.plans: list[torch.Tensor] = []
        self.copies: list[torch.Tensor] = []
        self.reals: list[torch.Tensor] = []

    def __call__(self, *, task, seed, bank, policy, macro_step, td) -> None:
        if policy != self.policy:
            return
        for key in (self.plan_key, self.history_key, self.next_key):
            if td.get(key, None) is None:
                raise KeyError(f"PlanRecorder needs {key!r} in the step TensorDict")
        real = td.get(self.next_key).detach().float().cpu()
        real = real.reshape(-1, *real.shape[-3:])
        plan = td.get(self.plan_key).detach().float().cpu()
        self.plans.append(plan.reshape(-1, *plan.shape[-4:]))
        self.copies.append(
            td.get(self.history_key)[..., -1, :, :, :].float().cpu().reshape(real.shape)
        )
        self.reals.append(real)
        if self.context_keys is not None:
            ctx = td.select(*self.context_keys).clone().reshape(-1)
            ctx.set(("target", "video_plan"), self.reals[-1][:, None])
            self._contexts.append(ctx.cpu())

    def contexts(self) -> TensorDictBase:
        """The kept step contexts ``[N]`` (needs ``context_keys``)."""
        if self.context_keys is None:
            raise ValueError("PlanRecorder(context_keys=None) keeps no contexts")
        if not self._contexts:
            raise ValueError(f"PlanRecorder saw no step of policy {self.policy!r}")
        return torch.cat(self._contexts)

    def tensors(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(plans [N, F, C, h, w], copy-baseline latents [N, C, h, w], real next [N, C, h, w])``."""
        if not self.plans:
            raise ValueError(f"PlanRecorder saw no step of policy {self.policy!r}")
        return torch.cat(self.plans), torch.cat(self.copies), torch.cat(self.reals)


def _reencode_shift(codec, latents: torch.Tensor) -> float:
    """MSE moved by a decode / re-encode round trip (how far off the codec's manifold)."""
    with torch.no_grad():
        return float(((codec.encode(codec.decode(latents)) - latents) ** 2).mean())


def plan_metrics(plans: torch.Tensor, copies: torch.Tensor, reals: torch.Tensor) -> dict[str, Any]:
    """Plan MSE against the copy-latest-frame and mean-frame baselines (see :func:`plan_quality`).

    Args:
        plans: ``[N, F, C, h, w]`` plans; every frame is compared with ``reals``.
        copies: ``[N, C, h, w]`` latest history latents (the copy baseline).
        reals: ``[N, C, h, w]`` real latents at the end of the chunk.

    Examples:
        >>> real, copy = torch.ones(4, 2, 3, 3), torch.zeros(4, 2, 3, 3)
        >>> plan_metrics(real[:, None], copy, real)["ratio"]
        0.0
        >>> plan_metrics(copy[:, None], copy, real)["ratio"]
        1.0
    """
    if plans.ndim != 5 or copies.shape != reals.shape or plans.shape[0] != reals.shape[0]:
        raise ValueError(
            f"plans [N, F, C, h, w] and copies / reals [N, C, h, w] expected, got "
            f"{tuple(plans.shape)}, {tuple(copies.shape)}, {tuple(reals.shape)}"
        )
    copy_mse = float(((copies - reals) ** 2).mean())
    plan_mse = float(((plans - reals[:, None]) ** 2).mean())

    def ratio(mse):
        return round(mse / copy_mse, 4) if copy_mse > 0 else float("inf")

    per_frame = []
    for f in range(plans.shape[1]):
        mse = float(((plans[:, f] - reals) ** 2).mean())
        per_frame.append({"plan_mse": round(mse, 6), "ratio": ratio(mse)})
    return {
        "plan_mse": round(plan_mse, 6),
        "copy_mse": round(copy_mse, 6),
        "mean_frame_mse": round(float((reals**2).mean()), 6),
        "ratio": ratio(plan_mse),
        "per_frame": per_frame,
        "contexts": int(plans.shape[0]),
    }


def plan_quality(
    model: WorldActionModel,
    codec: Any,
    env_fn: Callable[[], Any],
    seeds: Sequence[int],
    *,
    banks: Sequence[int] = (0,),
    max_macro_steps: int | None = None,
    task: str | None = None,
    policy: Any = None,
    progress: bool = False,
    reliance: bool = True,
) -> dict[str, Any]:
    """How well ``model``'s video plan predicts the real next latent, closed loop.

    The model acts (deployment graph, locked noise as in paired evaluation) on scene
    ``seeds`` x noise ``banks``; at every macro-step its plan is compared with the real
    latent of the frame at the end of the executed chunk, against two baselines: the
    latest history latent (copy) and the data mean (the zero latent, since latents are
    normalised).

    Args:
        model: the WAM whose plans are measured.
        codec: the frame codec of the release (``None`` skips the manifold check).
        env_fn: builds the WAM env (``make_wam_env``); see ``paired_evaluate``.
        seeds: scene seeds.

    Keyword Args:
        banks: noise banks.
        max_macro_steps: episode limit (None: the env's).
        task: task name for the noise bank (None: read from the env).
        policy: the policy that acts (default ``WAMPolicy(model)``).
        progress: show a progress bar.
        reliance: also run :func:`plan_reliance` on the roll-out's own contexts
            (under ``"reliance"``).

    Returns:
        ``{"plan_mse", "copy_mse", "mean_frame_mse", "ratio" (plan / copy),
        "per_frame": [{"plan_mse", "ratio"}, ...], "contexts", "reencode_plan",
        "reencode_real"}``; MSEs in the codec's normalised latent space. Every plan
        frame is compared with the latent at the end of the chunk.
    """
    from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
    from torchrl_wamopd.modules import WAMPolicy

    rec = PlanRecorder("model", context_keys=model.in_keys if reliance else None)
    spec = PairedSpec(
        env_fn,
        seeds=list(seeds),
        noise_banks=list(banks),
        max_macro_steps=max_macro_steps,
        task=task,
        progress_bar=progress,
    )
    paired_evaluate(
        {"model": policy if policy is not None else WAMPolicy(model)}, spec, on_step=rec
    )
    out = recorded_diagnostics(model, rec, codec)
    out["units"] = len(list(seeds)) * len(list(banks))
    return out


def recorded_diagnostics(
    model: WorldActionModel, recorder: PlanRecorder, codec: Any = None
) -> dict[str, Any]:
    """:func:`plan_quality`'s numbers from a recorder that watched an evaluation already run."""
    plans, copies, reals = recorder.tensors()
    out = plan_metrics(plans, copies, reals)
    if codec is not None:
        out["reencode_plan"] = round(_reencode_shift(codec, plans[:, -1]), 6)
        out["reencode_real"] = round(_reencode_shift(codec, reals), 6)
    if recorder.context_keys is not None:
        out["reliance"] = plan_reliance(model, recorder.contexts(), max_contexts=None)
    return out


@torch.no_grad()
def plan_reliance(
    model: WorldActionModel,
    contexts: TensorDictBase,
    *,
    seed: int = 0,
    max_contexts: int | None = 512,
    future_key: Any = ("target", "video_plan"),
    target_key: Any = ("target", "action_chunk"),
) -> dict[str, float]:
    """How much ``model``'s action chunk depends on the plan it is given.

    With the history fixed and action noises ``eps_A``, ``eps_B``: ``a(z, eps)`` is the
    chunk under plan ``z`` (model's own plan ``z_own`` from fixed video noise, the
    real future latent ``z_real``, or ``z_other``, the own plan of another context).
    All MSEs in the model's normalised action space:

    - ``noise_spread``: ``|a(z_own, eps_A) - a(z_own, eps_B)|^2``, what noise alone moves;
    - ``other_plan_change``: ``|a(z_other, eps_A) - a(z_own, eps_A)|^2``;
    - ``real_future_change``: ``|a(z_real, eps_A) - a(z_own, eps_A)|^2``;
    - ``other_plan_ratio`` = ``other_plan_change / noise_spread`` (0 when the plan is
      ignored; a plan-reading decoder gives >> 1);
    - ``reliance`` = ``|a(z_other, eps_A) - a(z_own, eps_B)|^2 / noise_spread``: exactly 1
      for a model that ignores its plan;
    - when ``target_key`` is present, ``action_mse_own`` / ``action_mse_real`` /
      ``action_mse_other``: error to the demonstrated chunk under each plan.

    Args:
        model: the WAM.
        contexts: ``[N]`` contexts with the model's inputs and ``future_key``.

    Keyword Args:
        seed: seeds the noises and the permutation that picks ``z_other``.
        max_contexts: use the first ``max_contexts`` contexts (``None``: all).
        future_key: the real future latent ``[N, F, C, h, w]``.
        target_key: the demonstrated chunk (env units), optional.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2,
        ...     action_dim=3, latent_channels=2, latent_size=4, proprio_dim=4)
        >>> ctx = TensorDict({("history", "latents"): torch.randn(6, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.randn(6, 2, 2, 3),
        ...     ("history", "mask"): torch.ones(6, 2, dtype=torch.bool),
        ...     "proprio": torch.randn(6, 4), "task_cond": torch.zeros(6, 3),
        ...     ("target", "video_plan"): torch.randn(6, 1, 2, 4, 4)}, [6])
        >>> r = plan_reliance(WorldActionModel(cfg), ctx)
        >>> sorted(r)[:4]
        ['contexts', 'noise_spread', 'other_plan_change', 'other_plan_ratio']
    """
    if future_key not in contexts.keys(True):
        raise KeyError(f"plan_reliance needs the real future latent {future_key!r} in contexts")
    ctx = contexts.reshape(-1)
    if max_contexts is not None:
        ctx = ctx[: int(max_contexts)]
    n = ctx.shape[0]
    if n < 2:
        raise ValueError(f"plan_reliance needs >= 2 contexts (another context's plan), got {n}")
    c = model.config
    gen = torch.Generator().manual_seed(seed)
    # a derangement: every context gets another context's plan
    perm = (torch.arange(n) + torch.randint(1, n, (1,), generator=gen)) % n
    shapes = model.noise_shapes
    eps_v = torch.randn((n, *shapes[model.keys.noise_video]), generator=gen)
    eps_a = torch.randn((n, *shapes[model.keys.noise_action]), generator=gen)
    eps_b = torch.randn((n, *shapes[model.keys.noise_action]), generator=gen)
    inputs = [k for k in model.in_keys if k not in shapes]
    td = ctx.select(*inputs).clone()
    context = model.context(td)
    own = model.sample_video(context, eps_v)
    real = ctx.get(future_key).float().reshape(n, c.plan_frames, *c.latent_shape)

    def act(plan, eps):
        return model.sample_action(context, plan, eps)

    a_own, a_own_b = act(own, eps_a), act(own, eps_b)
    a_real, a_other = act(real, eps_a), act(own[perm], eps_a)

    def mse(x, y):
        return float(((x - y) ** 2).mean())

    spread = mse(a_own, a_own_b)
    tiny = 1e-12
    out = {
        "noise_spread": round(spread, 6),
        "other_plan_change": round(mse(a_other, a_own), 6),
        "real_future_change": round(mse(a_real, a_own), 6),
        "other_plan_ratio": round(mse(a_other, a_own) / max(spread, tiny), 3),
        "real_future_ratio": round(mse(a_real, a_own) / max(spread, tiny), 3),
        "reliance": round(mse(a_other, a_own_b) / max(spread, tiny), 3),
        "contexts": n,
    }
    if target_key in ctx.keys(True):
        target = model.normalize_action(ctx.get(target_key).float())
        out["action_mse_own"] = round(mse(a_own, target), 6)
        out["action_mse_real"] = round(mse(a_real, target), 6)
        out["action_mse_other"] = round(mse(a_other, target), 6)
    return out
