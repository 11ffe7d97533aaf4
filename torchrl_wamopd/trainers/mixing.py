"""DAgger-style beta mixing: with probability beta the teacher's chunk is executed."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_wamopd.modules import WAMPolicy

__all__ = ["BetaMixingPolicy"]


class BetaMixingPolicy(TensorDictModuleBase):
    """Run the student, then execute the teacher's chunk instead with probability ``beta``.

    The stored context is always the student's (its ``"video_plan"``, noise and
    history), so teacher labels stay on student-visited histories; only the executed
    ``"action"`` changes. ``("mixing", "teacher_executed")`` records the coin flip.
    With ``beta = 0`` this is exactly the student policy (the teacher is not run).

    Args:
        student: the student's :class:`~torchrl_wamopd.modules.WAMPolicy`.
        teacher: the teacher's :class:`~torchrl_wamopd.modules.WAMPolicy`.

    Keyword Args:
        beta: probability of executing the teacher's chunk.
        generator: draws the coin flips and the teacher's noise (explicit randomness).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_wamopd.models import WAMConfig
        >>> from torchrl_wamopd.modules import WorldActionModel
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> s = WAMPolicy(WorldActionModel(cfg, sampler="consistency"))
        >>> t = WAMPolicy(WorldActionModel(cfg, sampler="euler", video_steps=2, action_steps=2))
        >>> mix = BetaMixingPolicy(s, t, beta=1.0, generator=torch.Generator().manual_seed(0))
        >>> td = TensorDict({("history", "latents"): torch.randn(2, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.zeros(2, 2, 2, 3),
        ...     ("history", "mask"): torch.ones(2, 2, dtype=torch.bool),
        ...     "proprio": torch.zeros(2, 4), "task_cond": torch.zeros(2, 3)}, [2])
        >>> mix(td)["mixing", "teacher_executed"].tolist()
        [True, True]
    """

    def __init__(
        self,
        student: WAMPolicy,
        teacher: WAMPolicy,
        *,
        beta: float = 0.0,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {beta}")
        self.student, self.teacher = student, teacher
        self.beta = float(beta)
        self.generator = generator
        self.in_keys = list(student.in_keys)
        self.out_keys = [*student.out_keys, ("mixing", "teacher_executed")]

    @property
    def noise_shapes(self):
        """The student's noise shapes (paired evaluation feeds the student's noise)."""
        return self.student.noise_shapes

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.student(tensordict)
        lead = tensordict.batch_size
        flips = torch.rand(lead, generator=self.generator) < self.beta
        if flips.any():
            ctx = tensordict.select(*self.teacher.model.in_keys).clone(False)
            gen = self.generator
            shapes = self.teacher.noise_shapes
            for key, shape in shapes.items():
                ctx.set(key, torch.randn((*lead, *shape), generator=gen))
            self.teacher(ctx)
            action = tensordict.get(self.student.action_key)
            teacher_action = ctx.get(self.teacher.action_key).to(action.dtype)
            mask = flips.reshape(*lead, *([1] * (action.ndim - len(lead))))
            tensordict.set(self.student.action_key, torch.where(mask, teacher_action, action))
        tensordict.set(("mixing", "teacher_executed"), flips)
        return tensordict
