"""WAMFlowMatchingLoss: teacher pretraining by conditional flow matching (paper eq. cfm)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.utils import NestedKey

from torchrl_wamopd.modules.world_action_model import WorldActionModel
from torchrl_wamopd.objectives._common import ContextKeys
from torchrl_wamopd.objectives._wam_loss import (
    WAMLoss,
    get_key,
    masked_reduce,
    model_view,
    sample_weight,
    shift_sigma,
)
from torchrl_wamopd.utils.checks import check_choice, check_float, check_tensor

__all__ = ["WAMFlowMatchingLoss"]


class WAMFlowMatchingLoss(WAMLoss):
    """Conditional flow matching on the next video latent and on the action chunk.

    ``x_sigma = (1 - sigma) x0 + sigma eps``, target velocity ``eps - x0`` (paper eqs.
    linear-flow-path and cfm), sigma drawn uniformly and shifted per modality (video
    ``video_shift``, action ``action_shift``). The action branch is conditioned on the
    ground-truth next latent (teacher forcing). Actions are compared in the model's
    normalised space.

    Residual world models (``WAMConfig.plan_residual``) run the video flow on the
    normalised change from the latest history latent (:meth:`WorldActionModel.to_flow`)
    and regress their clean prediction directly: the video term is then
    ``||x0_hat(x_sigma, sigma) - x0||^2`` (the velocity error weighted by sigma^2, which
    stays finite as sigma -> 0).

    Plan mixing (``plan_mix`` = p > 0): each context's action branch is conditioned,
    with probability p, on the model's own detached plan estimate ``x0_hat`` from the
    same video forward pass instead of the real next latent, so that the action decoder
    reads the plan (inverse dynamics from the real future) and tolerates generated plans
    (the plans it will be given at deployment). No extra forward pass.

    Randomness: ``(sigma, eps)`` are read from ``("fm", "sigma_video")`` ``[B]``,
    ``("fm", "noise_video")``, ``("fm", "sigma_action")``, ``("fm", "noise_action")`` when
    present, else drawn from ``generator``.

    Args:
        model: the :class:`~torchrl_wamopd.modules.WorldActionModel` being trained.

    Keyword Args:
        video_coeff: weight of ``loss_video_fm``.
        action_coeff: weight of ``loss_action_fm``.
        video_shift / action_shift: sigma shifts (default: the model's sampler shifts).
        plan_mix: probability of conditioning the action on the model's own detached
            plan estimate rather than the real next latent (0: pure teacher forcing).
        action_proprio_dropout: probability that a context's action branch runs with
            its proprio token hidden (its chunk must then come from the frames and the
            plan: inverse dynamics through the plan). The video branch keeps it.
        reduction: ``"mean"`` | ``"sum"`` | ``"none"``.
        generator: draws sigma and eps when not given.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> loss = WAMFlowMatchingLoss(WorldActionModel(cfg))
        >>> td = TensorDict({("history", "latents"): torch.randn(4, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.zeros(4, 2, 2, 3),
        ...     ("history", "mask"): torch.ones(4, 2, dtype=torch.bool),
        ...     "proprio": torch.randn(4, 4), "task_cond": torch.randn(4, 3),
        ...     ("target", "video_plan"): torch.randn(4, 1, 2, 4, 4),
        ...     ("target", "action_chunk"): torch.randn(4, 2, 3)}, [4])
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_action_fm', 'loss_video_fm']
    """

    @dataclass
    class _AcceptedKeys(ContextKeys):
        """Keys read by the loss (all renamable with :meth:`set_keys`).

        Attributes:
            hist_latents, hist_actions, hist_mask, proprio, task_cond: the context.
            target_video: ground-truth next latent ``[B, F, C, h, w]``.
            target_action: ground-truth executed chunk ``[B, H, A]`` (env units).
            sigma_video, noise_video, sigma_action, noise_action: optional explicit randomness.
            plan_draw: optional ``[B]`` uniforms deciding plan mixing (``< plan_mix``: own plan).
            proprio_draw: optional ``[B]`` uniforms deciding the action's proprio dropout.
            collector_mask: optional ``[B]`` padding mask (True = real).
            action_mask: optional ``[H]`` / ``[B, H]`` mask of real actions.
        """

        target_video: NestedKey = ("target", "video_plan")
        target_action: NestedKey = ("target", "action_chunk")
        sigma_video: NestedKey = ("fm", "sigma_video")
        noise_video: NestedKey = ("fm", "noise_video")
        sigma_action: NestedKey = ("fm", "sigma_action")
        noise_action: NestedKey = ("fm", "noise_action")
        plan_draw: NestedKey = ("fm", "plan_draw")
        proprio_draw: NestedKey = ("fm", "proprio_draw")

    model_network: WorldActionModel
    model_network_params: TensorDictParams
    target_model_network_params: TensorDictParams
    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    _network = "model_network"
    _optional_keys = frozenset(
        {
            "sigma_video",
            "noise_video",
            "sigma_action",
            "noise_action",
            "plan_draw",
            "proprio_draw",
            "collector_mask",
            "action_mask",
        }
    )
    _schedulable_buffers = frozenset({"video_coeff", "action_coeff"})
    out_keys = ["loss_video_fm", "loss_action_fm", "video_fm_mse", "action_fm_mse"]

    def __init__(
        self,
        model: WorldActionModel,
        *,
        video_coeff: float = 1.0,
        action_coeff: float = 1.0,
        video_shift: float | None = None,
        action_shift: float | None = None,
        plan_mix: float = 0.0,
        action_proprio_dropout: float = 0.0,
        reduction: str = "mean",
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        if not isinstance(model, WorldActionModel):
            raise TypeError(f"model must be a WorldActionModel, got {type(model)}")
        plan_mix = check_float(plan_mix, "plan_mix", low=0.0, high=1.0)
        self.action_proprio_dropout = check_float(
            action_proprio_dropout, "action_proprio_dropout", low=0.0, high=1.0
        )
        video_coeff = check_float(video_coeff, "video_coeff", low=0.0)
        action_coeff = check_float(action_coeff, "action_coeff", low=0.0)
        for name, value in (("video_shift", video_shift), ("action_shift", action_shift)):
            if value is not None:
                check_float(value, name, low=0.0, low_open=True)
        check_choice(reduction, "reduction", ("mean", "sum", "none"))
        self.plan_mix = plan_mix
        self.convert_to_functional(model, "model_network")
        self.register_buffer("video_coeff", torch.tensor(float(video_coeff)))
        self.register_buffer("action_coeff", torch.tensor(float(action_coeff)))
        self.video_shift = model.video_shift if video_shift is None else float(video_shift)
        self.action_shift = model.action_shift if action_shift is None else float(action_shift)
        self.reduction = reduction
        self.generator = generator

    def _sigma(self, td, key, batch, shift, device):
        """Explicit sigma ``[B]`` from ``td`` (used as given), else a shifted uniform draw."""
        value = td.get(key, None)
        if value is not None:
            return value.reshape(batch).to(device)
        return shift_sigma(torch.rand(batch, generator=self.generator), shift).to(device)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k, model, name = self.tensor_keys, self.model_network, type(self).__name__
        td = tensordict.reshape(-1) if tensordict.ndim != 1 else tensordict
        if td.shape[0] == 0:
            raise ValueError(f"{name}: the input batch {tuple(tensordict.batch_size)} is empty")
        c = model.config
        x0_v = get_key(td, k.target_video, name)
        x0_a = get_key(td, k.target_action, name)
        for key, value, tail in ((k.target_video, x0_v, (c.plan_frames, *c.latent_shape)),
                                 (k.target_action, x0_a, (c.chunk, c.action_dim))):  # fmt: skip
            check_tensor(value, f"{name} input {key!r}", shape=(td.shape[0], *tail),
                         kind="float", finite=True)  # fmt: skip
        x0_v = x0_v.float()
        x0_a = model.normalize_action(x0_a.float())
        b, dev = x0_v.shape[0], x0_v.device
        w = sample_weight(td, k, b, dev)
        amask = td.get(k.action_mask, None)
        aw = (
            w.view(b, 1, 1)
            if amask is None
            else w.view(b, 1, 1) * amask.reshape(-1, x0_a.shape[1], 1).to(w)
        )
        with self.model_network_params.to_module(model):
            ctx = model.context(model_view(model, td, k, name))
            s_v = self._sigma(td, k.sigma_video, b, self.video_shift, dev)
            e_v = self._draw(td, k.noise_video, x0_v.shape, dev)
            sv = s_v.view(b, *([1] * (x0_v.ndim - 1)))
            r0 = model.to_flow(ctx, x0_v)
            x_v = (1 - sv) * r0 + sv * e_v
            if model.config.plan_residual:
                x0_hat = model.network.video_clean(**ctx, x_video=x_v, sigma=s_v)
                err_v = (x0_hat - r0) ** 2
            else:
                v_vid = model.video_velocity(ctx, x_v, s_v)
                err_v = (v_vid - (e_v - r0)) ** 2
                x0_hat = x_v - sv * v_vid
            plan = x0_v
            if self.plan_mix > 0:
                draw = td.get(k.plan_draw, None)
                if draw is None:
                    draw = torch.rand(b, generator=self.generator)
                own = (draw.reshape(b).to(dev) < self.plan_mix).view(sv.shape)
                plan = torch.where(own, model.from_flow(ctx, x0_hat.detach()), x0_v)
            s_a = self._sigma(td, k.sigma_action, b, self.action_shift, dev)
            e_a = self._draw(td, k.noise_action, x0_a.shape, dev)
            sa = s_a.view(b, 1, 1)
            hide = None
            if self.action_proprio_dropout > 0:
                draw = td.get(k.proprio_draw, None)
                if draw is None:
                    draw = torch.rand(b, generator=self.generator)
                hide = draw.reshape(b).to(dev) < self.action_proprio_dropout
            v_act = model.action_velocity(
                ctx, plan, (1 - sa) * x0_a + sa * e_a, s_a, hide_proprio=hide
            )
            err_a = (v_act - (e_a - x0_a)) ** 2
        vid = masked_reduce(err_v, w.view(b, *([1] * (x0_v.ndim - 1))), self.reduction)
        act = masked_reduce(err_a, aw, self.reduction)
        return TensorDict(
            {
                "loss_video_fm": self.video_coeff * vid,
                "loss_action_fm": self.action_coeff * act,
                "video_fm_mse": vid.detach(),
                "action_fm_mse": act.detach(),
            },
            batch_size=[b] if self.reduction == "none" else [],
        )
