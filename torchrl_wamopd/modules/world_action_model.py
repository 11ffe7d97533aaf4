"""The World Action Model as a TensorDict module: history in, video plan then action chunk out.

Normalisation convention (one rule, everywhere):

* At the TensorDict boundary, actions and proprioception are in **env units**:
  ``("history", "actions")``, ``"proprio"``, ``"action_chunk"``, ``"action"`` and the
  teacher label ``("teacher", "action_chunk")``.
* Video quantities are always in the codec's **normalised latent** space
  (``("history", "latents")``, ``"video_plan"``, ``("teacher", "video_plan")``).
* Inside the model (velocities, samplers, noise ``("noise", "action")``) actions and
  proprio are normalised with the model's buffers ``action_mean/std`` and
  ``proprio_mean/std``, which travel with the checkpoint. Losses compare actions in
  this normalised space (:meth:`WorldActionModel.normalize_action`).

The samplers' numerics (grids, Karras coefficients, the integration loop) are in
:mod:`~torchrl_wamopd.modules.flow_sampling` (``shifted_sigmas`` is re-exported here).
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_wamopd.models.transformer import WAMConfig, WorldActionTransformer
from torchrl_wamopd.modules.flow_sampling import karras_coefficients, shifted_sigmas, solve_flow
from torchrl_wamopd.utils.checks import check_float, check_int, check_tensor

__all__ = ["WAMKeys", "WorldActionModel", "shifted_sigmas"]

_WEIGHTS = "model.safetensors"
_CONFIG = "config.json"


@dataclass
class WAMKeys:
    """TensorDict keys a :class:`WorldActionModel` reads and writes (docs/interfaces.md)."""

    hist_latents: NestedKey = ("history", "latents")
    hist_actions: NestedKey = ("history", "actions")
    hist_mask: NestedKey = ("history", "mask")
    proprio: NestedKey = "proprio"
    task_cond: NestedKey = "task_cond"
    video_plan: NestedKey = "video_plan"
    action_chunk: NestedKey = "action_chunk"
    noise_video: NestedKey = ("noise", "video")
    noise_action: NestedKey = ("noise", "action")


class WorldActionModel(TensorDictModuleBase):
    """LingBot-VA (teacher) / Flash-WAM (student) policy head around a shared transformer.

    Deployment order (paper eq. student-forward): ``z = f_vid(h)`` then
    ``a = f_act(h, sg(z))``. Two samplers:

    * ``"euler"`` (teacher): Euler integration of the flow ODE from sigma = 1 to 0,
      ``video_steps`` / ``action_steps`` steps with shifts ``video_shift`` /
      ``action_shift``.
    * ``"consistency"`` (student): the one-step consistency map at sigma = 1; action
      ``f = x_sigma - sigma v``; video Karras ``f = c_skip x_sigma - c_out v`` with
      ``c_skip = sd^2 / (sigma^2 + sd^2)``, ``c_out = sigma sd / sqrt(sigma^2 + sd^2)``,
      ``sd = sigma_data = 0.5`` (more steps re-noise the endpoint with the same noise).

    Noise: the ``noise`` argument, else the td's ``("noise", ...)`` entry (replay), else
    drawn from ``generator`` -- and always written back, so any call can be replayed.

    Inputs are checked by key: layout ``[*batch, ...]``, finite, the history mask bool,
    and float entries (noise included) of the model's dtype (``float32`` unless the
    model was cast; ``task_cond`` of any float dtype is cast to ``float32``).

    Args:
        network: the :class:`~torchrl_wamopd.models.WorldActionTransformer` (or a
            :class:`~torchrl_wamopd.models.WAMConfig` to build one).

    Keyword Args:
        sampler: ``"euler"`` or ``"consistency"``.
        video_steps / action_steps: default sampler steps (None: 10 for euler, 1 for
            consistency).
        video_shift / action_shift: Euler schedule shifts.
        sigma_data: the Karras sigma_d of the video consistency map.
        keys: a :class:`WAMKeys` to rename the keys.

    Examples:
        >>> from tensordict import TensorDict
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> model = WorldActionModel(cfg, sampler="consistency")
        >>> td = TensorDict({("history", "latents"): torch.randn(5, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.zeros(5, 2, 2, 3),
        ...     ("history", "mask"): torch.ones(5, 2, dtype=torch.bool),
        ...     "proprio": torch.randn(5, 4), "task_cond": torch.randn(5, 3)}, [5])
        >>> out = model(td)
        >>> out["video_plan"].shape, out["action_chunk"].shape, out["noise", "action"].shape
        (torch.Size([5, 1, 2, 4, 4]), torch.Size([5, 2, 3]), torch.Size([5, 2, 3]))
    """

    def __init__(
        self,
        network: WorldActionTransformer | WAMConfig,
        *,
        sampler: Literal["euler", "consistency"] = "euler",
        video_steps: int | None = None,
        action_steps: int | None = None,
        video_shift: float = 5.0,
        action_shift: float = 1.0,
        sigma_data: float = 0.5,
        keys: WAMKeys | None = None,
    ):
        super().__init__()
        if isinstance(network, WAMConfig):
            network = WorldActionTransformer(network)
        if not isinstance(network, WorldActionTransformer):
            raise TypeError(
                f"network must be a WorldActionTransformer or WAMConfig, got {type(network)}"
            )
        if sampler not in ("euler", "consistency"):
            raise ValueError(f"sampler must be 'euler' or 'consistency', got {sampler!r}")
        self.network = network
        self.sampler = sampler
        default = 10 if sampler == "euler" else 1
        self.video_steps = check_int(
            video_steps if video_steps is not None else default, "video_steps", low=1
        )
        self.action_steps = check_int(
            action_steps if action_steps is not None else default, "action_steps", low=1
        )
        self.video_shift = check_float(video_shift, "video_shift", low=0.0, low_open=True)
        self.action_shift = check_float(action_shift, "action_shift", low=0.0, low_open=True)
        self.sigma_data = check_float(sigma_data, "sigma_data", low=0.0, low_open=True)
        if keys is not None and not isinstance(keys, WAMKeys):
            raise TypeError(f"keys must be a WAMKeys, got {type(keys).__name__}")
        self.keys = keys if keys is not None else WAMKeys()
        c = network.config
        self.register_buffer("action_mean", torch.zeros(c.action_dim))
        self.register_buffer("action_std", torch.ones(c.action_dim))
        self.register_buffer("proprio_mean", torch.zeros(max(c.proprio_dim, 0)))
        self.register_buffer("proprio_std", torch.ones(max(c.proprio_dim, 0)))
        if c.plan_residual:
            # per-channel std of (next latent - latest latent): the residual flow's unit
            self.register_buffer("plan_delta_std", torch.ones(c.latent_channels))
        k = self.keys
        self.in_keys = [k.hist_latents, k.hist_actions, k.hist_mask, k.proprio]
        if c.task_cond_dim > 0:
            self.in_keys.append(k.task_cond)
        self.out_keys = [k.video_plan, k.action_chunk, k.noise_video, k.noise_action]

    # -- configuration --------------------------------------------------------------------
    @property
    def config(self) -> WAMConfig:
        """The network's :class:`WAMConfig`."""
        return self.network.config

    @property
    def noise_shapes(self) -> dict[NestedKey, tuple[int, ...]]:
        """Shapes (without batch) of the noise each sampler consumes."""
        c = self.config
        return {
            self.keys.noise_video: (c.plan_frames, *c.latent_shape),
            self.keys.noise_action: (c.chunk, c.action_dim),
        }

    def sampler_config(self) -> dict:
        """The JSON-able sampler settings (saved with the checkpoint)."""
        return {
            "sampler": self.sampler,
            "video_steps": self.video_steps,
            "action_steps": self.action_steps,
            "video_shift": self.video_shift,
            "action_shift": self.action_shift,
            "sigma_data": self.sigma_data,
        }

    def set_normalization(
        self,
        *,
        action_mean: torch.Tensor | None = None,
        action_std: torch.Tensor | None = None,
        proprio_mean: torch.Tensor | None = None,
        proprio_std: torch.Tensor | None = None,
        plan_delta_std: torch.Tensor | None = None,
        min_std: float = 1e-3,
    ) -> WorldActionModel:
        """Set the action / proprio statistics (env units); stds are floored at ``min_std``.

        ``plan_delta_std`` ``[C]`` (residual plans only): per-channel std of the change
        from the latest history latent to the next one, the unit of the residual flow.
        """
        if plan_delta_std is not None and not self.config.plan_residual:
            raise ValueError("plan_delta_std needs a WAMConfig with plan_residual=True")
        for name, value in (
            ("action_mean", action_mean),
            ("action_std", action_std),
            ("proprio_mean", proprio_mean),
            ("proprio_std", proprio_std),
            ("plan_delta_std", plan_delta_std),
        ):
            if value is None:
                continue
            buf = getattr(self, name)
            value = torch.as_tensor(value, dtype=buf.dtype).reshape(-1)
            if value.shape != buf.shape:
                raise ValueError(
                    f"{name} must have shape {tuple(buf.shape)}, got {tuple(value.shape)}"
                )
            if name.endswith("std"):
                value = value.clamp_min(min_std)
            buf.copy_(value)
        return self

    def normalize_action(self, action: torch.Tensor) -> torch.Tensor:
        """Env units -> model space, over the last dim."""
        return (action - self.action_mean) / self.action_std

    def denormalize_action(self, action: torch.Tensor) -> torch.Tensor:
        """Model space -> env units, over the last dim."""
        return action * self.action_std + self.action_mean

    def normalize_proprio(self, proprio: torch.Tensor) -> torch.Tensor:
        """Env units -> model space."""
        return (proprio - self.proprio_mean) / self.proprio_std

    # -- context ------------------------------------------------------------------------
    def _get(
        self, td: TensorDictBase, key: NestedKey, tail: tuple[int, ...] | None = None,
        kind: str = "float",
    ) -> torch.Tensor:  # fmt: skip
        """``td[key]``; with ``tail``, checked by layout ``[*batch, *tail]``, kind and finiteness."""
        value = td.get(key, None)
        if value is None:
            raise KeyError(f"{type(self).__name__} needs the key {key!r}, missing from the input")
        if tail is not None:
            name = f"{type(self).__name__} input {key!r}"
            check_tensor(value, name, shape=(*td.batch_size, *tail), kind=kind, finite=True)
            self._check_dtype(value, name, key)
            if value.device.type != self.action_mean.device.type:
                raise ValueError(
                    f"{name} is on {value.device}, the model on {self.action_mean.device}"
                )
        return value

    def _check_dtype(self, value: torch.Tensor, name: str, key: NestedKey | None = None) -> None:
        """A float input must have the model's dtype (``task_cond`` is cast: any float)."""
        dtype = self.action_mean.dtype
        if value.is_floating_point() and value.dtype != dtype and key != self.keys.task_cond:
            raise TypeError(
                f"{name} must be {dtype} (the model's dtype), got {value.dtype}; "
                f"cast it with .to({dtype})"
            )

    def context(self, td: TensorDictBase | dict) -> dict[str, torch.Tensor]:
        """Model-space conditioning tensors (flattened to one batch dim) from ``td``.

        A dict already returned by this method is passed through.
        """
        if isinstance(td, dict):
            return td
        c, k = self.config, self.keys
        lead = td.batch_size
        n = int(torch.Size(lead).numel()) if len(lead) else 1
        if n == 0:
            raise ValueError(f"{type(self).__name__}: the input batch {tuple(lead)} is empty")

        def flat(x, tail):
            return self._get(td, x, tail, "bool" if x == k.hist_mask else "float").reshape(n, *tail)

        ctx = {
            "hist_latents": flat(k.hist_latents, (c.history, *c.latent_shape)),
            "hist_actions": self.normalize_action(
                flat(k.hist_actions, (c.history, c.chunk, c.action_dim))
            ),
            "hist_mask": flat(k.hist_mask, (c.history,)),
            "proprio": None,
            "task_cond": None,
        }
        # history entries that are not real must not leak through their content either
        m = ctx["hist_mask"]
        ctx["hist_latents"] = torch.where(m[:, :, None, None, None], ctx["hist_latents"], 0.0)
        ctx["hist_actions"] = torch.where(m[:, :, None, None], ctx["hist_actions"], 0.0)
        if c.proprio_dim > 0:
            ctx["proprio"] = self.normalize_proprio(flat(k.proprio, (c.proprio_dim,)))
        if c.task_cond_dim > 0:
            ctx["task_cond"] = flat(k.task_cond, (c.task_cond_dim,)).float()
        return ctx

    # -- velocities and endpoints ----------------------------------------------------------
    @staticmethod
    def _sigma(sigma, n, device) -> torch.Tensor:
        sigma = torch.as_tensor(sigma, dtype=torch.float32, device=device)
        return sigma.expand(n) if sigma.ndim == 0 else sigma.reshape(n)

    def _plan_frame(self, ctx: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """``(latest history latent [N, 1, C, h, w], delta std [1, 1, C, 1, 1])``."""
        anchor = ctx["hist_latents"][:, -1:]
        return anchor, self.plan_delta_std.view(1, 1, -1, 1, 1)

    def to_flow(self, td, plan: torch.Tensor) -> torch.Tensor:
        """Latent-space plan ``[N, F, C, h, w]`` -> the space the video flow runs in.

        Residual models: ``(plan - latest latent) / plan_delta_std``; otherwise identity.
        ``td`` is the context (a td or a :meth:`context` dict).
        """
        if not self.config.plan_residual:
            return plan
        anchor, std = self._plan_frame(self.context(td))
        return (plan - anchor) / std

    def from_flow(self, td, x: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`to_flow`: flow-space ``x`` -> latent-space plan."""
        if not self.config.plan_residual:
            return x
        anchor, std = self._plan_frame(self.context(td))
        return anchor + std * x

    def video_velocity(self, td, x_video: torch.Tensor, sigma) -> torch.Tensor:
        """``v_vid(x_sigma, sigma, h)`` ``[N, F, C, h, w]`` (paper eq. cfm); ``td`` or a context dict."""
        ctx = self.context(td)
        s = self._sigma(sigma, x_video.shape[0], x_video.device)
        return self.network.video_velocity(**ctx, x_video=x_video, sigma=s)

    def action_velocity(
        self, td, plan: torch.Tensor, x_action: torch.Tensor, sigma, *, hide_proprio=None
    ) -> torch.Tensor:
        """``v_act(x_sigma, sigma, h, z)`` ``[N, H, A]`` in model space (paper eq. cfm).

        ``plan`` is a latent-space plan. Residual models hand it to the network in the
        video flow's space (:meth:`to_flow`: its normalised change from the latest
        latent), the space their plan tokens always live in, so the action decoder
        reads the predicted motion directly. ``hide_proprio``: see
        :meth:`WorldActionTransformer.action_velocity` (training only).
        """
        ctx = self.context(td)
        s = self._sigma(sigma, x_action.shape[0], x_action.device)
        return self.network.action_velocity(
            **ctx, plan=self.to_flow(ctx, plan), x_action=x_action, sigma=s,
            hide_proprio=hide_proprio,
        )  # fmt: skip

    def karras_coefficients(self, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(c_skip, c_out)`` of the video consistency map at ``sigma`` (:func:`karras_coefficients`)."""
        return karras_coefficients(sigma, self.sigma_data)

    def video_endpoint(self, td, x_video: torch.Tensor, sigma) -> torch.Tensor:
        """Clean-endpoint estimate ``f_vid(x_sigma, sigma)`` under this model's parameterisation.

        consistency: Karras ``c_skip x - c_out v``; euler: ``x - sigma v``. Residual
        models (``plan_residual``) predict the endpoint directly, for both samplers
        (``x`` itself at sigma = 0, the boundary condition). In flow space.
        """
        s = self._sigma(sigma, x_video.shape[0], x_video.device)
        if self.config.plan_residual:
            ctx = self.context(td)
            x0 = self.network.video_clean(**ctx, x_video=x_video, sigma=s)
            return torch.where((s > 0).view(-1, 1, 1, 1, 1), x0, x_video)
        v = self.video_velocity(td, x_video, s)
        s = s.view(-1, 1, 1, 1, 1)
        if self.sampler == "consistency":
            c_skip, c_out = self.karras_coefficients(s)
            return c_skip * x_video - c_out * v
        return x_video - s * v

    def action_endpoint(
        self, td, plan: torch.Tensor, x_action: torch.Tensor, sigma
    ) -> torch.Tensor:
        """Clean-endpoint estimate ``f_act = x_sigma - sigma v`` (model space)."""
        s = self._sigma(sigma, x_action.shape[0], x_action.device)
        v = self.action_velocity(td, plan, x_action, s)
        return x_action - s.view(-1, 1, 1) * v

    # -- samplers (differentiable; model space) --------------------------------------------
    def _solve(self, noise: torch.Tensor, steps: int, shift: float, endpoint, velocity):
        """Integrate a flow from ``noise`` to sigma = 0 with this model's sampler (:func:`solve_flow`)."""
        return solve_flow(noise, steps, shift, endpoint, velocity, sampler=self.sampler)

    def sample_video(
        self, td, noise: torch.Tensor, *, num_steps: int | None = None
    ) -> torch.Tensor:
        """Video plan ``z`` ``[N, F, C, h, w]`` (latent space) from flow-space ``noise``."""
        ctx = self.context(td)
        steps = num_steps if num_steps is not None else self.video_steps
        x = self._solve(
            noise,
            steps,
            self.video_shift,
            lambda x, s: self.video_endpoint(ctx, x, s),
            lambda x, s: self.video_velocity(ctx, x, s),
        )
        return self.from_flow(ctx, x)

    def sample_action(
        self, td, plan: torch.Tensor, noise: torch.Tensor, *, num_steps: int | None = None
    ) -> torch.Tensor:
        """Normalised action chunk ``[N, H, A]`` from ``noise`` given ``plan`` (used as given)."""
        ctx = self.context(td)
        steps = num_steps if num_steps is not None else self.action_steps
        return self._solve(
            noise,
            steps,
            self.action_shift,
            lambda x, s: self.action_endpoint(ctx, plan, x, s),
            lambda x, s: self.action_velocity(ctx, plan, x, s),
        )

    # -- TensorDict API --------------------------------------------------------------------
    def _noise(self, td, key, noise, generator) -> torch.Tensor:
        lead = td.batch_size
        n = int(torch.Size(lead).numel()) if len(lead) else 1
        shape = self.noise_shapes[key]
        if noise is None:
            noise = td.get(key, None)
        if noise is None:
            dev = self.action_mean.device
            noise = torch.randn((n, *shape), generator=generator, device=dev)
        if tuple(noise.shape[-len(shape) :]) != tuple(shape) or noise.numel() != n * int(
            torch.Size(shape).numel()
        ):
            raise ValueError(
                f"noise for {key!r} must be [*batch, {', '.join(map(str, shape))}] with batch "
                f"{tuple(lead)}, got {tuple(noise.shape)}"
            )
        check_tensor(noise, f"noise for {key!r}", kind="float", finite=True)
        self._check_dtype(noise, f"noise for {key!r}")
        return noise.reshape(n, *shape).to(self.action_mean.device)

    def plan_video(
        self,
        td: TensorDictBase,
        *,
        num_steps: int | None = None,
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> TensorDictBase:
        """Write ``"video_plan"`` (z, model space) and ``("noise", "video")``; returns ``td``."""
        k = self.keys
        eps = self._noise(td, k.noise_video, noise, generator)
        z = self.sample_video(td, eps, num_steps=num_steps)
        lead = td.batch_size
        td.set(k.noise_video, eps.reshape(*lead, *eps.shape[1:]))
        td.set(k.video_plan, z.reshape(*lead, *z.shape[1:]))
        return td

    def act(
        self,
        td: TensorDictBase,
        *,
        num_steps: int | None = None,
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> TensorDictBase:
        """Write ``"action_chunk"`` (env units) from the history and the **detached** ``"video_plan"``."""
        k, c = self.keys, self.config
        n = int(torch.Size(td.batch_size).numel()) if len(td.batch_size) else 1
        plan = self._get(td, k.video_plan).detach().reshape(n, c.plan_frames, *c.latent_shape)
        eps = self._noise(td, k.noise_action, noise, generator)
        a = self.denormalize_action(self.sample_action(td, plan, eps, num_steps=num_steps))
        lead = td.batch_size
        td.set(k.noise_action, eps.reshape(*lead, *eps.shape[1:]))
        td.set(k.action_chunk, a.reshape(*lead, *a.shape[1:]))
        return td

    def forward(self, tensordict: TensorDictBase, *, generator: torch.Generator | None = None):
        """Deployment order: :meth:`plan_video`, then :meth:`act` on the detached plan."""
        self.plan_video(tensordict, generator=generator)
        return self.act(tensordict, generator=generator)

    # -- checkpoints ---------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``model.safetensors`` (network + normalisation buffers) and ``config.json``.

        A model carrying LoRA adapters is saved merged (on a copy; ``self`` is unchanged);
        use :func:`~torchrl_wamopd.modules.save_lora_adapters` for the adapters alone.
        """
        from torchrl_wamopd.models._checkpoint import save_checkpoint
        from torchrl_wamopd.modules.lora import has_lora, merge_lora

        model = merge_lora(copy.deepcopy(self)) if has_lora(self) else self
        cfg = {"network": asdict(self.config), "sampler": self.sampler_config()}
        return save_checkpoint(model, cfg, directory, weights=_WEIGHTS, config_name=_CONFIG)

    @classmethod
    def from_pretrained(cls, directory: str | Path, **sampler_overrides) -> WorldActionModel:
        """Load a model written by :meth:`save_pretrained`; keywords override the sampler settings."""
        from torchrl_wamopd.models._checkpoint import build_config, load_config, load_state

        path = Path(directory) / _CONFIG
        cfg = load_config(path, fields=("network", "sampler"))
        if "network" not in cfg or not isinstance(cfg.get("sampler", {}), dict):
            raise ValueError(f"config file {path} needs a 'network' object (and a 'sampler' one)")
        network_cfg = build_config(cfg["network"], WAMConfig, path)
        try:
            model = cls(network_cfg, **{**cfg.get("sampler", {}), **sampler_overrides})
        except (TypeError, ValueError) as err:
            raise type(err)(f"config file {path} (sampler): {err}") from err
        load_state(model, path.parent / _WEIGHTS)
        return model
