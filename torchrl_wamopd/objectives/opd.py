"""OPDLoss: the paper's deployment-consistent on-policy distillation objective."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.utils import NestedKey

from torchrl_wamopd.modules.world_action_model import WorldActionModel
from torchrl_wamopd.objectives._common import COEFF_BUFFERS, PENALTIES, ContextKeys
from torchrl_wamopd.objectives._wam_loss import (
    WAMLoss,
    get_key,
    masked_reduce,
    model_view,
    penalty,
    sample_weight,
)
from torchrl_wamopd.utils.checks import check_bool, check_choice, check_float

__all__ = ["OPDLoss", "gradient_interaction"]

_REDUCTIONS = ("mean", "sum", "none")


def _check_layout(value: torch.Tensor, key: NestedKey, *allowed: tuple[int, ...]) -> None:
    """Refuse a tensor whose shape is none of ``allowed`` (the error names key and shapes)."""
    if tuple(value.shape) not in [tuple(a) for a in allowed]:
        want = " or ".join(str(list(a)) for a in allowed)
        raise ValueError(f"OPDLoss: {key!r} has shape {list(value.shape)}, expected {want}")


def _check_label(value: torch.Tensor, key: NestedKey, shape: tuple[int, ...]) -> torch.Tensor:
    """A teacher label as float, checked by layout and for NaN / inf."""
    _check_layout(value, key, shape)
    if not value.is_floating_point():
        raise TypeError(f"OPDLoss: {key!r} must be a float tensor, got {value.dtype}")
    value = value.float()
    if not torch.isfinite(value).all():
        bad = int((~torch.isfinite(value)).flatten(1).any(1).sum())
        raise ValueError(f"OPDLoss: {key!r} holds NaN or inf in {bad} of {shape[0]} contexts")
    return value


class OPDLoss(WAMLoss):
    """On-policy distillation of a one-step WAM student (paper eq. objective).

    On the stored student history ``h_S`` the student runs its deployment graph (paper
    eq. student-forward): ``z_S = f_vid(h_S)`` (one-step plan), ``a_S = f_act(h_S,
    sg(z_S))``. Against the frozen teacher's coherent labels ``(z_T, a_T)``::

        L = video_coeff  * rho_d(z_S - z_T)
          + action_coeff * rho_d(a_S - a_T)
          + flow_coeff   * || v_act(eps_a, 1, h_S, sg(z_S)) - (eps_a - a_T) ||^2

    with ``rho_d(e) = d^2 (sqrt(1 + (e/d)^2) - 1)`` (``penalty="pseudo_huber"``; also
    ``"huber"``, ``"l2"``). Actions are compared in the student's normalised space (the
    labels are stored in env units). ``action_only=True`` drops the video term (the
    plan is still produced by the student and conditions the action).

    Noise: the one-step solve uses ``("noise", "video")`` / ``("noise", "action")`` (the
    noise the student consumed at collection) when present; the flow-matching
    ``eps_a`` is ``("noise", "flow")`` when present; anything absent is drawn from
    ``generator``. Masks: ``("history", "mask")`` conditions the model; samples with
    ``("collector", "mask")`` False or no valid history entry get weight 0; an
    ``"action_mask"`` ``[H]`` / ``[B, H]`` excludes padded actions.

    Args:
        student: the (JointLoRA'd) student :class:`~torchrl_wamopd.modules.WorldActionModel`.

    Keyword Args:
        video_coeff / action_coeff / flow_coeff: ``(lambda_z, lambda_a, lambda_FM)``,
            paper ``(1, 1, 0.2)``; buffers, so schedules can change them.
        delta: the pseudo-Huber / Huber delta (the paper does not state it; default 1.0).
        penalty: ``"pseudo_huber"`` | ``"huber"`` | ``"l2"``.
        action_only: the ablation without the video term.
        reduction: ``"mean"`` | ``"sum"`` | ``"none"``.
        generator: draws absent noise.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> loss = OPDLoss(WorldActionModel(cfg, sampler="consistency"))
        >>> td = TensorDict({("history", "latents"): torch.randn(4, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.zeros(4, 2, 2, 3),
        ...     ("history", "mask"): torch.ones(4, 2, dtype=torch.bool),
        ...     "proprio": torch.randn(4, 4), "task_cond": torch.randn(4, 3),
        ...     ("teacher", "video_plan"): torch.randn(4, 1, 2, 4, 4),
        ...     ("teacher", "action_chunk"): torch.randn(4, 2, 3)}, [4])
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_action', 'loss_flow', 'loss_video']
        >>> loss(td.set(("teacher", "action_chunk"), torch.randn(4, 3, 2)))
        Traceback (most recent call last):
        ...
        ValueError: OPDLoss: ('teacher', 'action_chunk') has shape [4, 3, 2], expected [4, 2, 3]
    """

    @dataclass
    class _AcceptedKeys(ContextKeys):
        """Keys read by the loss (all renamable with :meth:`set_keys`).

        Attributes:
            hist_latents, hist_actions, hist_mask, proprio, task_cond: the student history.
            teacher_video: ``z_T`` ``[B, F, C, h, w]``.
            teacher_action: ``a_T`` ``[B, H, A]`` (env units).
            noise_video, noise_action: the student's solve noise (optional).
            noise_flow: eps_a of the flow-matching term (optional).
            collector_mask: ``[B]`` padding mask (optional, True = real).
            action_mask: ``[H]`` / ``[B, H]`` real-action mask (optional).
        """

        teacher_video: NestedKey = ("teacher", "video_plan")
        teacher_action: NestedKey = ("teacher", "action_chunk")
        noise_video: NestedKey = ("noise", "video")
        noise_action: NestedKey = ("noise", "action")
        noise_flow: NestedKey = ("noise", "flow")

    student_network: WorldActionModel
    student_network_params: TensorDictParams
    target_student_network_params: TensorDictParams
    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    _optional_keys = frozenset({"noise_video", "noise_action", "noise_flow"})
    _schedulable_buffers = COEFF_BUFFERS
    out_keys = ["loss_video", "loss_action", "loss_flow", "video_error", "action_error",
                "action_error_env", "flow_error"]  # fmt: skip

    def __init__(
        self,
        student: WorldActionModel,
        *,
        video_coeff: float = 1.0,
        action_coeff: float = 1.0,
        flow_coeff: float = 0.2,
        delta: float = 1.0,
        penalty: str = "pseudo_huber",
        action_only: bool = False,
        reduction: str = "mean",
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        if not isinstance(student, WorldActionModel):
            raise TypeError(f"student must be a WorldActionModel, got {type(student)}")
        # a negative coefficient turns the term into gradient ascent: refused
        video_coeff = check_float(video_coeff, "OPDLoss video_coeff", low=0.0)
        action_coeff = check_float(action_coeff, "OPDLoss action_coeff", low=0.0)
        flow_coeff = check_float(flow_coeff, "OPDLoss flow_coeff", low=0.0)
        check_choice(penalty, "OPDLoss penalty", PENALTIES)
        delta = check_float(delta, "OPDLoss delta", low=0.0, low_open=True)
        check_bool(action_only, "OPDLoss action_only")
        if action_coeff == flow_coeff == 0.0 and (action_only or video_coeff == 0.0):
            raise ValueError(
                "OPDLoss: video_coeff, action_coeff and flow_coeff weight every trained term "
                "by 0 (nothing to train); give one of them a value > 0"
            )
        check_choice(reduction, "OPDLoss reduction", _REDUCTIONS)
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"OPDLoss generator must be a torch.Generator, got {generator!r}")
        self.convert_to_functional(student, "student_network")
        self.register_buffer("video_coeff", torch.tensor(float(video_coeff)))
        self.register_buffer("action_coeff", torch.tensor(float(action_coeff)))
        self.register_buffer("flow_coeff", torch.tensor(float(flow_coeff)))
        self.delta, self.penalty, self.action_only = float(delta), penalty, bool(action_only)
        self.reduction = reduction
        self.generator = generator

    def _noise(self, td, key, shape, device):
        value = td.get(key, None)
        if value is not None:
            _check_layout(value, key, shape)
            return value.to(device)
        return torch.randn(shape, generator=self.generator).to(device)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k, student, name = self.tensor_keys, self.student_network, type(self).__name__
        if tensordict.ndim == 0:
            raise ValueError(f"{name} needs a batch of contexts, got batch_size=[]")
        td = tensordict.reshape(-1) if tensordict.ndim != 1 else tensordict
        b = td.shape[0]
        shapes = student.noise_shapes
        video_shape = (b, *shapes[student.keys.noise_video])
        action_shape = (b, *shapes[student.keys.noise_action])
        # labels are checked by layout (a [B, A, H] chunk must not broadcast as [B, H, A])
        z_t = _check_label(get_key(td, k.teacher_video, name), k.teacher_video, video_shape)
        a_t_env = _check_label(get_key(td, k.teacher_action, name), k.teacher_action, action_shape)
        dev = z_t.device
        eps_v = self._noise(td, k.noise_video, video_shape, dev)
        eps_a = self._noise(td, k.noise_action, action_shape, dev)
        eps_f = self._noise(td, k.noise_flow, action_shape, dev)
        cmask = td.get(k.collector_mask, None)
        if cmask is not None:
            _check_layout(cmask, k.collector_mask, (b,), (b, 1))
        w = sample_weight(td, k, b, dev)
        amask = td.get(k.action_mask, None)
        chunk = shapes[student.keys.noise_action][0]
        aw = w.view(b, 1, 1)
        if amask is not None:
            _check_layout(amask, k.action_mask, (chunk,), (b, chunk))
            aw = aw * amask.reshape(-1, chunk, 1).to(w)
        vw = w.view(b, *([1] * (z_t.ndim - 1)))
        with self.student_network_params.to_module(student):
            ctx = student.context(model_view(student, td, k, name))
            a_t = student.normalize_action(a_t_env)
            z_s = student.sample_video(ctx, eps_v)  # one-step plan
            plan = z_s.detach()  # deployment stop-gradient
            a_s = student.sample_action(ctx, plan, eps_a)
            v_f = student.action_velocity(ctx, plan, eps_f, 1.0)
            a_s_env = student.denormalize_action(a_s)
        vid = masked_reduce(penalty(z_s - z_t, self.penalty, self.delta), vw, self.reduction)
        act = masked_reduce(penalty(a_s - a_t, self.penalty, self.delta), aw, self.reduction)
        flow = masked_reduce((v_f - (eps_f - a_t)) ** 2, aw, self.reduction)
        loss_video = torch.zeros_like(vid) if self.action_only else self.video_coeff * vid
        with torch.no_grad():
            diag = {
                "video_error": masked_reduce((z_s - z_t) ** 2, vw, self.reduction),
                "action_error": masked_reduce((a_s - a_t) ** 2, aw, self.reduction),
                "action_error_env": masked_reduce((a_s_env - a_t_env) ** 2, aw, self.reduction),
                "flow_error": flow.detach(),
            }
        return TensorDict(
            {
                "loss_video": loss_video,
                "loss_action": self.action_coeff * act,
                "loss_flow": self.flow_coeff * flow,
                **diag,
            },
            batch_size=[b] if self.reduction == "none" else [],
        )


def gradient_interaction(
    loss_td: TensorDictBase,
    params,
    *,
    video_key: NestedKey = "loss_video",
    action_key: NestedKey = "loss_action",
) -> torch.Tensor:
    """Cosine similarity between the video-loss and action-loss gradients on ``params``.

    The paper's "per-modality gradient interaction" on the shared JointLoRA parameters:
    ``cos(grad L_video, grad L_action)`` over the concatenated gradients (parameters a
    loss does not reach count as zeros). The graph is kept, so the losses can still be
    back-propagated afterwards.

    Args:
        loss_td: the output of :class:`OPDLoss` (not reduced with ``"none"``).
        params: parameters, or ``(name, parameter)`` pairs (e.g. ``lora_parameters(student)``).

    Examples:
        >>> p = torch.nn.Parameter(torch.tensor([1.0, 2.0]))
        >>> td = TensorDict({"loss_video": (p * torch.tensor([1.0, 0.0])).sum(),
        ...                  "loss_action": (p * torch.tensor([1.0, 1.0])).sum()}, [])
        >>> round(gradient_interaction(td, [p]).item(), 4)
        0.7071
    """
    params = [p[1] if isinstance(p, tuple) else p for p in params]
    if not params:
        raise ValueError("gradient_interaction needs at least one parameter")

    def flat_grad(key):
        loss = loss_td.get(key, None)
        if loss is None:
            raise KeyError(f"gradient_interaction needs {key!r} in the loss TensorDict")
        if not loss.requires_grad:
            return torch.zeros(sum(p.numel() for p in params))
        grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
        return torch.cat(
            [
                (g if g is not None else torch.zeros_like(p)).reshape(-1)
                for g, p in zip(grads, params)
            ]
        )

    gv, ga = flat_grad(video_key), flat_grad(action_key)
    return torch.nn.functional.cosine_similarity(gv, ga, dim=0, eps=1e-12).detach()
