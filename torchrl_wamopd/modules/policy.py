"""WAMPolicy: the stateless TorchRL policy around a :class:`WorldActionModel`."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_wamopd.modules.world_action_model import WorldActionModel

__all__ = ["WAMPolicy"]


class WAMPolicy(TensorDictModuleBase):
    """Collector / evaluation policy: history keys in, executed chunk out.

    Reads the model's history keys (``("history", ...)``, ``"proprio"``, ``"task_cond"``),
    runs the deployment order (plan, then act on the detached plan) and writes
    ``"action"`` (the chunk to execute, env units, ``[B, H, A]``; ``[B, A]`` when
    ``H == 1``), ``"action_chunk"``, ``"video_plan"`` and ``("noise", "video")`` /
    ``("noise", "action")``. Noise already present in the input td is used as given
    (that is how paired evaluation feeds locked noise); otherwise it is drawn from
    ``generator``. The window itself lives in the TensorDict (see
    :class:`~torchrl_wamopd.transforms.WAMHistory`), so the policy holds no state.

    Args:
        model: the :class:`WorldActionModel`.

    Keyword Args:
        action_key: where the executed chunk is written (default ``"action"``).
        generator: draws the noise when the td has none.
        no_grad: run without autograd (default True: collection and evaluation).
        fresh_noise: ignore noise already in the td and draw new noise every call. Use
            it in collectors: TorchRL's ``step_mdp`` carries the previous step's root
            entries (noise included) into the next step, which would otherwise make
            every chunk of a trajectory reuse one draw. Keep ``False`` (default) where
            noise is fed explicitly, as in paired evaluation.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> policy = WAMPolicy(WorldActionModel(cfg, sampler="consistency"))
        >>> td = TensorDict({("history", "latents"): torch.randn(1, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.zeros(1, 2, 2, 3),
        ...     ("history", "mask"): torch.tensor([[False, True]]),
        ...     "proprio": torch.zeros(1, 4), "task_cond": torch.zeros(1, 3)}, [1])
        >>> policy(td)["action"].shape, policy.noise_shapes[("noise", "video")]
        (torch.Size([1, 2, 3]), (1, 2, 4, 4))
    """

    def __init__(
        self,
        model: WorldActionModel,
        *,
        action_key: NestedKey = "action",
        generator: torch.Generator | None = None,
        no_grad: bool = True,
        fresh_noise: bool = False,
    ):
        super().__init__()
        if not isinstance(model, WorldActionModel):
            raise TypeError(f"model must be a WorldActionModel, got {type(model)}")
        self.model = model
        self.action_key = action_key
        self.generator = generator
        self.no_grad = no_grad
        self.fresh_noise = bool(fresh_noise)
        self.in_keys = list(model.in_keys)
        self.out_keys = [action_key, *model.out_keys]

    @property
    def noise_shapes(self) -> dict[NestedKey, tuple[int, ...]]:
        """Shapes (without batch) of ``("noise", "video")`` and ``("noise", "action")``."""
        return self.model.noise_shapes

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.fresh_noise:
            tensordict.exclude(*self.noise_shapes, inplace=True)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.no_grad):
            self.model.plan_video(tensordict, generator=self.generator)
            self.model.act(tensordict, generator=self.generator)
        chunk = tensordict.get(self.model.keys.action_chunk)
        if self.model.config.chunk == 1:
            chunk = chunk.squeeze(-2)
        tensordict.set(self.action_key, chunk)
        return tensordict
