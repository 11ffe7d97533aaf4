"""WAMPolicy: the stateless TorchRL policy around a :class:`WorldActionModel`."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_wamopd.modules.world_action_model import WorldActionModel
from torchrl_wamopd.utils.checks import check_bool, check_float

__all__ = ["WAMPolicy", "find_world_action_model"]


def find_world_action_model(module: torch.nn.Module) -> WorldActionModel:
    """The one :class:`WorldActionModel` that ``module`` is or holds.

    Args:
        module: a ``WorldActionModel`` or any module containing exactly one (for
            example the Gaussian-chunk actor of
            :func:`~torchrl_wamopd.baselines.make_student_ppo_modules`).

    Returns:
        The model.

    Raises:
        TypeError: ``module`` holds no ``WorldActionModel``, or several.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> wam = WorldActionModel(cfg, sampler="consistency")
        >>> find_world_action_model(torch.nn.Sequential(wam)) is wam
        True
    """
    if isinstance(module, WorldActionModel):
        return module
    found = [m for m in module.modules() if isinstance(m, WorldActionModel)]
    if len(found) != 1:
        raise TypeError(
            f"expected a WorldActionModel or a module holding exactly one, got "
            f"{type(module).__name__} holding {len(found)}"
        )
    return found[0]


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

    ``model`` may also be a TensorDict module that *holds* one ``WorldActionModel``
    and computes ``"action"`` itself, such as the Gaussian-chunk PPO actor of
    :func:`~torchrl_wamopd.baselines.make_student_ppo_modules`. The policy then
    only manages the noise (and autograd) and calls that module.

    Args:
        model: the :class:`WorldActionModel`, or a module wrapping exactly one.

    Keyword Args:
        action_key: where the executed chunk is written (default ``"action"``); for a
            wrapping module, the module decides.
        generator: draws the noise when the td has none (``None``: torch's global RNG).
        no_grad: run without autograd (default True: collection and evaluation).
        fresh_noise: ignore noise already in the td and write new noise, drawn from
            ``generator``, into it before every call (video first, then action), so the
            td holds exactly the noise that was consumed and a loss can replay it. Use
            it in collectors: TorchRL's ``step_mdp`` carries the previous step's root
            entries (noise included) into the next step, which would otherwise make
            every chunk of a trajectory reuse one draw. Keep ``False`` (default) where
            noise is fed explicitly, as in paired evaluation.
        noise_scale: the sampler's temperature: the noise (fed or drawn) is multiplied
            by it before the model consumes it, and the td holds the scaled noise (what
            was consumed). ``1`` (default) is the trained sampler; ``0`` starts every
            solve from zero, the deterministic policy. A scaled policy's
            :meth:`fingerprint_extras` names the scale, so evaluation caches never mix
            it with the unscaled one. Feed noise every call (paired evaluation) or use
            ``fresh_noise=True``: noise carried over from the previous step would be
            scaled again.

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
        >>> fresh = WAMPolicy(policy.model, generator=torch.Generator().manual_seed(0),
        ...                   fresh_noise=True)
        >>> first = fresh(td)["noise", "action"].clone()
        >>> bool((fresh(td)["noise", "action"] != first).all())  # a new draw every call
        True
        >>> cold = WAMPolicy(policy.model, noise_scale=0.0)
        >>> bool(cold(td.clone())["noise", "action"].abs().max() == 0), cold.fingerprint_extras()
        (True, {'noise_scale': 0.0})
    """

    def __init__(
        self,
        model: WorldActionModel | TensorDictModuleBase,
        *,
        action_key: NestedKey = "action",
        generator: torch.Generator | None = None,
        no_grad: bool = True,
        fresh_noise: bool = False,
        noise_scale: float = 1.0,
    ):
        super().__init__()
        self.noise_scale = check_float(noise_scale, "noise_scale", low=0.0)
        if not isinstance(model, torch.nn.Module):
            raise TypeError(f"model must be a WorldActionModel, got {type(model)}")
        wam = find_world_action_model(model)
        self.model = wam
        # a wrapping module (e.g. a PPO actor) computes the action itself
        self.actor = None if model is wam else model
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None, got {generator!r}")
        self.action_key = action_key
        self.generator = generator
        self.no_grad = check_bool(no_grad, "no_grad")
        self.fresh_noise = check_bool(fresh_noise, "fresh_noise")
        if self.actor is None:
            self.in_keys = list(wam.in_keys)
            self.out_keys = [action_key, *wam.out_keys]
        else:
            noise = set(wam.noise_shapes)
            self.in_keys = [k for k in self.actor.in_keys if k not in noise]
            self.out_keys = list(dict.fromkeys([*self.actor.out_keys, *wam.noise_shapes]))

    @property
    def noise_shapes(self) -> dict[NestedKey, tuple[int, ...]]:
        """Shapes (without batch) of ``("noise", "video")`` and ``("noise", "action")``."""
        return self.model.noise_shapes

    def fingerprint_extras(self) -> dict:
        """Settings beyond the weights that change the actions: ``{"noise_scale": s}`` if scaled.

        Empty for the unscaled sampler, so its
        :func:`~torchrl_wamopd.evaluation.policy_fingerprint` stays that of its weights.
        """
        return {} if self.noise_scale == 1.0 else {"noise_scale": self.noise_scale}

    def _scale_noise(self, tensordict: TensorDictBase) -> None:
        if any(tensordict.get(k, None) is None for k in self.noise_shapes):
            self.draw_noise(tensordict)
        for key in self.noise_shapes:
            tensordict.set(key, tensordict.get(key) * self.noise_scale)

    def draw_noise(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write new sampler noise from ``generator`` into ``tensordict`` (video, then action).

        The draws are those the model itself would make from ``generator`` for a td
        without noise, so ``fresh_noise=True`` and an empty td give the same chunk.
        """
        lead = tuple(tensordict.batch_size)
        n = int(torch.Size(lead).numel()) if lead else 1
        dev = self.model.action_mean.device
        for key, shape in self.noise_shapes.items():
            noise = torch.randn((n, *shape), generator=self.generator, device=dev)
            tensordict.set(key, noise.reshape(*lead, *shape).to(tensordict.device or dev))
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.fresh_noise:
            self.draw_noise(tensordict)
        if self.noise_scale != 1.0:
            self._scale_noise(tensordict)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.no_grad):
            if self.actor is not None:
                return self.actor(tensordict)
            self.model.plan_video(tensordict, generator=self.generator)
            self.model.act(tensordict, generator=self.generator)
        chunk = tensordict.get(self.model.keys.action_chunk)
        if self.model.config.chunk == 1:
            chunk = chunk.squeeze(-2)
        tensordict.set(self.action_key, chunk)
        return tensordict
