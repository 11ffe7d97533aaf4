"""WAMConsistencyLoss: Flash-WAM-style consistency distillation into a one-step student."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.utils import NestedKey

from torchrl_wamopd.modules.world_action_model import WorldActionModel, shifted_sigmas
from torchrl_wamopd.objectives._common import COEFF_BUFFERS, PENALTIES, ContextKeys
from torchrl_wamopd.objectives._wam_loss import (
    WAMLoss,
    get_key,
    masked_reduce,
    model_view,
    penalty,
    sample_weight,
)

__all__ = ["WAMConsistencyLoss"]


class WAMConsistencyLoss(WAMLoss):
    """Consistency distillation of a many-step teacher into a one-step student.

    Per modality, on the teacher's (shifted) Euler grid ``sigma_0 = 1 > ... > sigma_N = 0``
    an index ``n`` is drawn, ``x_n = (1 - sigma_n) x0 + sigma_n eps`` is formed, the frozen
    teacher advances it by one Euler step ``x_{n+1} = x_n + (sigma_{n+1} - sigma_n)
    v_T(x_n, sigma_n)``, and the student ``f_theta(x_n, sigma_n)`` is pulled towards the
    EMA target ``f_theta-(x_{n+1}, sigma_{n+1})`` (same clean endpoint; at sigma = 0 the
    map is the identity). Parameterisations are the student's (action ``f = x - sigma v``;
    video Karras ``c_skip x - c_out v``, ``sigma_d = 0.5``). Penalty: pseudo-Huber per
    modality, plus an action flow-matching regulariser ``||v_S(x_n, sigma_n) - (eps - x0)||^2``.
    The action branch is conditioned on the ground-truth next latent.

    The EMA target parameters are ``target_student_network_params``; update them with
    ``torchrl.objectives.SoftUpdate(loss, eps=...)``. Teacher and student must share the
    action normalisation (the student is initialised from the teacher).

    Randomness: ``("cd", "noise_video")``, ``("cd", "noise_action")`` and the integer grid
    indices ``("cd", "index_video")`` / ``("cd", "index_action")`` ``[B]`` in ``[0, N)``
    are used when present, else drawn from ``generator``.

    Args:
        student: a ``sampler="consistency"`` :class:`~torchrl_wamopd.modules.WorldActionModel`.
        teacher: the frozen teacher (its parameters are never updated).

    Keyword Args:
        num_steps: N, the teacher grid size (default the teacher's ``video_steps``).
        video_coeff / action_coeff / flow_coeff: term weights (buffers).
        delta: pseudo-Huber delta.
        penalty: ``"pseudo_huber"`` | ``"huber"`` | ``"l2"``.
        reduction: ``"mean"`` | ``"sum"`` | ``"none"``.
        generator: draws absent randomness.

    Examples:
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> teacher = WorldActionModel(cfg, video_steps=4, action_steps=4)
        >>> student = WorldActionModel(cfg, sampler="consistency")
        >>> student.load_state_dict(teacher.state_dict())
        <All keys matched successfully>
        >>> loss = WAMConsistencyLoss(student, teacher)
        >>> updater = SoftUpdate(loss, eps=0.95)
        >>> td = TensorDict({("history", "latents"): torch.randn(4, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.zeros(4, 2, 2, 3),
        ...     ("history", "mask"): torch.ones(4, 2, dtype=torch.bool),
        ...     "proprio": torch.randn(4, 4), "task_cond": torch.randn(4, 3),
        ...     ("target", "video_plan"): torch.randn(4, 1, 2, 4, 4),
        ...     ("target", "action_chunk"): torch.randn(4, 2, 3)}, [4])
        >>> sorted(k for k in loss(td).keys() if k.startswith("loss_"))
        ['loss_action_cd', 'loss_action_fm', 'loss_video_cd']
    """

    @dataclass
    class _AcceptedKeys(ContextKeys):
        """Keys read by the loss (all renamable with :meth:`set_keys`).

        Attributes:
            hist_latents, hist_actions, hist_mask, proprio, task_cond: the context.
            target_video: clean next latent ``[B, F, C, h, w]``.
            target_action: clean chunk ``[B, H, A]`` (env units).
            noise_video, noise_action, index_video, index_action: optional randomness.
            collector_mask, action_mask: optional masks.
        """

        target_video: NestedKey = ("target", "video_plan")
        target_action: NestedKey = ("target", "action_chunk")
        noise_video: NestedKey = ("cd", "noise_video")
        noise_action: NestedKey = ("cd", "noise_action")
        index_video: NestedKey = ("cd", "index_video")
        index_action: NestedKey = ("cd", "index_action")

    student_network: WorldActionModel
    student_network_params: TensorDictParams
    target_student_network_params: TensorDictParams
    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    _optional_keys = frozenset(
        {
            "noise_video",
            "noise_action",
            "index_video",
            "index_action",
            "collector_mask",
            "action_mask",
        }
    )
    _schedulable_buffers = COEFF_BUFFERS
    out_keys = ["loss_video_cd", "loss_action_cd", "loss_action_fm", "video_cd_error",
                "action_cd_error"]  # fmt: skip

    def __init__(
        self,
        student: WorldActionModel,
        teacher: WorldActionModel,
        *,
        num_steps: int | None = None,
        video_coeff: float = 1.0,
        action_coeff: float = 1.0,
        flow_coeff: float = 0.1,
        delta: float = 1.0,
        penalty: str = "pseudo_huber",
        reduction: str = "mean",
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        for name, m in (("student", student), ("teacher", teacher)):
            if not isinstance(m, WorldActionModel):
                raise TypeError(f"{name} must be a WorldActionModel, got {type(m)}")
        if student.sampler != "consistency":
            raise ValueError(f"the student needs sampler='consistency', got {student.sampler!r}")
        if penalty not in PENALTIES:
            raise ValueError(f"penalty must be one of {PENALTIES}, got {penalty!r}")
        if student.config.plan_residual != teacher.config.plan_residual:
            raise ValueError("student and teacher differ in WAMConfig.plan_residual")
        bufs = ["action_mean", "action_std", "proprio_mean", "proprio_std"]
        if student.config.plan_residual:
            bufs.append("plan_delta_std")
        for buf in bufs:
            if not torch.allclose(getattr(student, buf), getattr(teacher, buf)):
                raise ValueError(
                    f"student and teacher differ in {buf}; copy the teacher's statistics"
                )
        self.convert_to_functional(student, "student_network", create_target_params=True)
        self.teacher = teacher.requires_grad_(False)
        self.num_steps = int(num_steps if num_steps is not None else teacher.video_steps)
        self.register_buffer("video_coeff", torch.tensor(float(video_coeff)))
        self.register_buffer("action_coeff", torch.tensor(float(action_coeff)))
        self.register_buffer("flow_coeff", torch.tensor(float(flow_coeff)))
        self.delta, self.penalty, self.reduction = float(delta), penalty, reduction
        self.generator = generator

    def _index(self, td, key, shape, device) -> torch.Tensor:
        value = td.get(key, None)
        if value is not None:
            return value.reshape(shape).to(device)
        return torch.randint(0, self.num_steps, shape, generator=self.generator).to(device)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k, student, teacher, name = (
            self.tensor_keys,
            self.student_network,
            self.teacher,
            type(self).__name__,
        )
        td = tensordict.reshape(-1) if tensordict.ndim != 1 else tensordict
        x0_v = get_key(td, k.target_video, name).float()
        x0_a = teacher.normalize_action(get_key(td, k.target_action, name).float())
        b, dev = x0_v.shape[0], x0_v.device
        w = sample_weight(td, k, b, dev)
        vw = w.view(b, *([1] * (x0_v.ndim - 1)))
        aw = w.view(b, 1, 1)
        amask = td.get(k.action_mask, None)
        if amask is not None:
            aw = aw * amask.reshape(-1, x0_a.shape[1], 1).to(w)
        n_v = self._index(td, k.index_video, (b,), dev).long()
        n_a = self._index(td, k.index_action, (b,), dev).long()
        e_v = self._draw(td, k.noise_video, x0_v.shape, dev)
        e_a = self._draw(td, k.noise_action, x0_a.shape, dev)
        grid_v = shifted_sigmas(self.num_steps, teacher.video_shift, device=dev)
        grid_a = shifted_sigmas(self.num_steps, teacher.action_shift, device=dev)
        s_v, s_v1 = grid_v[n_v], grid_v[n_v + 1]
        s_a, s_a1 = grid_a[n_a], grid_a[n_a + 1]
        bv = (b, *([1] * (x0_v.ndim - 1)))
        view = model_view(teacher, td, k, name)
        t_ctx = teacher.context(view)  # the frozen teacher's context (no parameters in it)
        # the video flow's own space (residual models: change from the latest latent)
        r0 = teacher.to_flow(t_ctx, x0_v)
        x_v = (1 - s_v.view(bv)) * r0 + s_v.view(bv) * e_v
        x_a = (1 - s_a.view(b, 1, 1)) * x0_a + s_a.view(b, 1, 1) * e_a
        with torch.no_grad():
            x_v1 = x_v + (s_v1 - s_v).view(bv) * teacher.video_velocity(t_ctx, x_v, s_v)
            x_a1 = x_a + (s_a1 - s_a).view(b, 1, 1) * teacher.action_velocity(t_ctx, x0_v, x_a, s_a)
            with self.target_student_network_params.to_module(student):
                ctx = student.context(view)
                f_v_target = student.video_endpoint(ctx, x_v1, s_v1)
                f_a_target = student.action_endpoint(ctx, x0_v, x_a1, s_a1)
        with self.student_network_params.to_module(student):
            ctx = student.context(view)
            f_v = student.video_endpoint(ctx, x_v, s_v)
            v_a = student.action_velocity(ctx, x0_v, x_a, s_a)
            f_a = x_a - s_a.view(b, 1, 1) * v_a
        vid = masked_reduce(penalty(f_v - f_v_target, self.penalty, self.delta), vw, self.reduction)
        act = masked_reduce(penalty(f_a - f_a_target, self.penalty, self.delta), aw, self.reduction)
        fm = masked_reduce((v_a - (e_a - x0_a)) ** 2, aw, self.reduction)
        return TensorDict(
            {
                "loss_video_cd": self.video_coeff * vid,
                "loss_action_cd": self.action_coeff * act,
                "loss_action_fm": self.flow_coeff * fm,
                "video_cd_error": vid.detach(),
                "action_cd_error": act.detach(),
            },
            batch_size=[b] if self.reduction == "none" else [],
        )
