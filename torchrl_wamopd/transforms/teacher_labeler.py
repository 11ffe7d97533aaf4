"""TeacherLabeler: a frozen many-step teacher labels student contexts (paper §Method).

The labeller is the one place where the teacher runs. It reads a student context
(the history keys the :class:`~torchrl_wamopd.modules.WorldActionModel` reads), runs
the frozen teacher under ``no_grad`` and writes the coherent pair

* ``("teacher", "video_plan")`` -- ``z_T`` from the history, and
* ``("teacher", "action_chunk")`` -- ``a_T`` generated under ``z_T`` (mode
  ``"coherent"``, the paper's choice) or under the student's own plan ``z_S`` read
  from ``"video_plan"`` (mode ``"exact_condition"``, removing the paper's stated
  limitation that the teacher action is not queried at the student plan).

The teacher's noise is chosen by ``noise=``:

* ``"independent"`` (default): drawn from a
  :class:`~torchrl_wamopd.modules.LockedNoiseBank` (roles ``"teacher_video"`` /
  ``"teacher_action"``), so labels are reproducible in any process. Each context's
  noise key is ``(scene seed, macro-step index)`` when the context carries them
  (``seed_key`` / ``index_key``), else a SHA-256 digest of the context itself, so
  identical contexts always get identical labels. The teacher's draw is independent
  of the student's, so part of the label's difference from the student's output is
  noise the student can never match.
* ``"shared"``: the teacher's solve starts from exactly the noise the student
  consumed, the stored ``("noise", "video")`` / ``("noise", "action")`` entries that
  :class:`~torchrl_wamopd.modules.WAMPolicy` writes (label-noise pairing); the
  paper's own code can share it.

``noise_scale`` (default 1) multiplies that noise before the teacher's solves: the
teacher's sampling temperature, ``0`` being its deterministic solve.

It is a TorchRL :class:`~torchrl.envs.transforms.Transform`, usable

* on a replay buffer, labelling on write: ``rb.append_transform(labeler, invert=True)``
  (the labels are stored once and reused across epochs; reading is the identity);
* as a collector ``postproc`` (``labeler(batch)``);
* as an env transform (``TransformedEnv(env, labeler)``): reset and step outputs are
  labelled.
"""

from __future__ import annotations

import hashlib
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform

from torchrl_wamopd.modules import LockedNoiseBank, WorldActionModel
from torchrl_wamopd.utils.checks import check_float, check_tensor

__all__ = ["TeacherLabeler"]

_MODES = ("coherent", "exact_condition")
_NOISE = ("independent", "shared")


class TeacherLabeler(Transform):
    """Label student contexts with the frozen teacher's ``(z_T, a_T)``.

    Args:
        teacher: the frozen teacher :class:`~torchrl_wamopd.modules.WorldActionModel`
            (usually the many-step Euler sampler). Its parameters are frozen here.

    Keyword Args:
        mode: ``"coherent"`` (``a_T`` under ``z_T``; the paper) or ``"exact_condition"``
            (``a_T`` under the student's ``"video_plan"``).
        noise: ``"independent"`` (the teacher's own locked draw) or ``"shared"`` (the
            student's consumed noise, read from ``video_noise_key`` / ``action_noise_key``).
        noise_bank: where the teacher's noise comes from with ``noise="independent"``;
            default ``LockedNoiseBank("teacher", 0)``. Not used with ``"shared"``.
        noise_scale: the teacher's temperature: its solves start from this multiple of
            the noise above (``1``: the trained sampler; ``0``: the deterministic solve).
        batch_size: contexts labelled per teacher call (internal batching).
        video_steps / action_steps: teacher sampler steps (``None``: the teacher's own).
        seed_key / index_key: entries that identify a context for its noise key.
        video_label_key / action_label_key: where the labels are written.
        student_plan_key: the student's plan, read in ``"exact_condition"`` mode.
        video_noise_key / action_noise_key: the student's consumed noise, read with
            ``noise="shared"``.
        overwrite: relabel contexts that already carry labels (default ``False``: labels
            are computed once, e.g. when a checkpointed buffer is re-extended).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> teacher = WorldActionModel(cfg, sampler="euler", video_steps=2, action_steps=2)
        >>> labeler = TeacherLabeler(teacher, batch_size=2)
        >>> td = TensorDict({("history", "latents"): torch.randn(3, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.zeros(3, 2, 2, 3),
        ...     ("history", "mask"): torch.ones(3, 2, dtype=torch.bool),
        ...     "proprio": torch.randn(3, 4), "task_cond": torch.randn(3, 3)}, [3])
        >>> out = labeler(td)
        >>> out["teacher", "video_plan"].shape, out["teacher", "action_chunk"].shape
        (torch.Size([3, 1, 2, 4, 4]), torch.Size([3, 2, 3]))
        >>> torch.equal(labeler(td.clone())["teacher", "action_chunk"], out["teacher", "action_chunk"])
        True
        >>> td["noise", "video"], td["noise", "action"] = torch.randn(3, 1, 2, 4, 4), torch.randn(3, 2, 3)
        >>> shared = TeacherLabeler(teacher, noise="shared")(td.exclude("teacher"))
        >>> bool((shared["teacher", "action_chunk"] != out["teacher", "action_chunk"]).any())
        True
        >>> cold = TeacherLabeler(teacher, noise="shared", noise_scale=0.0)(td.exclude("teacher"))
        >>> zero = td.exclude("teacher").clone()
        >>> zero["noise"] = zero["noise"].apply(torch.zeros_like)  # the deterministic solve
        >>> torch.equal(TeacherLabeler(teacher, noise="shared")(zero)["teacher", "action_chunk"],
        ...             cold["teacher", "action_chunk"])
        True
    """

    def __init__(
        self,
        teacher: WorldActionModel,
        *,
        mode: Literal["coherent", "exact_condition"] = "coherent",
        noise: Literal["independent", "shared"] = "independent",
        noise_bank: LockedNoiseBank | None = None,
        noise_scale: float = 1.0,
        batch_size: int = 64,
        video_steps: int | None = None,
        action_steps: int | None = None,
        seed_key: NestedKey = "scene_seed",
        index_key: NestedKey = "macro_step",
        video_label_key: NestedKey = ("teacher", "video_plan"),
        action_label_key: NestedKey = ("teacher", "action_chunk"),
        student_plan_key: NestedKey = "video_plan",
        video_noise_key: NestedKey = ("noise", "video"),
        action_noise_key: NestedKey = ("noise", "action"),
        overwrite: bool = False,
    ):
        if not isinstance(teacher, WorldActionModel):
            raise TypeError(f"teacher must be a WorldActionModel, got {type(teacher)}")
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {mode!r}")
        if noise not in _NOISE:
            raise ValueError(f"noise must be one of {_NOISE}, got {noise!r}")
        if noise == "shared" and noise_bank is not None:
            raise ValueError(
                "noise='shared' reuses the student's stored noise; a noise_bank would be unused"
            )
        if noise_bank is not None and not callable(getattr(noise_bank, "noise", None)):
            raise TypeError(
                f"noise_bank must have a noise(seed=, role=, chunk_index=, shape=) method "
                f"(a LockedNoiseBank), got {type(noise_bank).__name__}"
            )
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        for name, steps in (("video_steps", video_steps), ("action_steps", action_steps)):
            if steps is not None and (not isinstance(steps, int) or steps < 1):
                raise ValueError(f"{name} must be None or an int >= 1, got {steps!r}")
        in_keys = list(teacher.in_keys)
        if mode == "exact_condition":
            in_keys.append(student_plan_key)
        if noise == "shared":
            in_keys += [video_noise_key, action_noise_key]
        super().__init__(in_keys=in_keys, out_keys=[video_label_key, action_label_key])
        self.teacher = teacher.eval()
        for p in self.teacher.parameters():
            p.requires_grad_(False)
        self.mode = mode
        self.noise = noise
        self.noise_bank = noise_bank if noise_bank is not None else LockedNoiseBank("teacher", 0)
        self.noise_scale = check_float(noise_scale, "noise_scale", low=0.0)
        self.batch_size = int(batch_size)
        self.video_steps, self.action_steps = video_steps, action_steps
        self.seed_key, self.index_key = seed_key, index_key
        self.video_label_key, self.action_label_key = video_label_key, action_label_key
        self.student_plan_key = student_plan_key
        self.video_noise_key, self.action_noise_key = video_noise_key, action_noise_key
        self.overwrite = bool(overwrite)

    # -- input layout --------------------------------------------------------------------
    def expected_shapes(self) -> dict[NestedKey, tuple[int, ...]]:
        """Per-context shape (without batch) of every key this labeller reads."""
        c, k = self.teacher.config, self.teacher.keys
        shapes = {
            k.hist_latents: (c.history, *c.latent_shape),
            k.hist_actions: (c.history, c.chunk, c.action_dim),
            k.hist_mask: (c.history,),
        }
        if c.proprio_dim > 0:
            shapes[k.proprio] = (c.proprio_dim,)
        if c.task_cond_dim > 0:
            shapes[k.task_cond] = (c.task_cond_dim,)
        if self.mode == "exact_condition":
            shapes[self.student_plan_key] = (c.plan_frames, *c.latent_shape)
        if self.noise == "shared":
            noise = self.teacher.noise_shapes
            shapes[self.video_noise_key] = noise[k.noise_video]
            shapes[self.action_noise_key] = noise[k.noise_action]
        return {key: tuple(v) for key, v in shapes.items() if key in self.in_keys}

    def check_input(self, tensordict: TensorDictBase) -> None:
        """Raise ``KeyError`` / ``ValueError`` / ``TypeError`` naming the key of a bad input.

        With ``noise="independent"``, ``seed_key`` / ``index_key`` (the noise key) must be
        integer tensors: a float one would be truncated into another context's noise.
        """
        have = tensordict.keys(True)
        missing = [k for k in self.in_keys if k not in have]
        if missing:
            hint = (
                " (noise='shared' reads the noise the student consumed)"
                if any(k in (self.video_noise_key, self.action_noise_key) for k in missing)
                else ""
            )
            raise KeyError(
                f"TeacherLabeler needs the keys {missing} (mode={self.mode!r}, "
                f"noise={self.noise!r}){hint}; the input has "
                f"{sorted(map(str, tensordict.keys(True, True)))}"
            )
        lead = tuple(tensordict.batch_size)
        for key, tail in self.expected_shapes().items():
            got = tuple(tensordict.get(key).shape)
            if got != lead + tail:
                raise ValueError(
                    f"TeacherLabeler: {key!r} must have shape [*batch, "
                    f"{', '.join(map(str, tail))}] = {lead + tail} for batch {lead}, got {got}"
                )
        if self.noise == "independent":  # the noise key: a float would be truncated into it
            for key in (self.seed_key, self.index_key):
                value = tensordict.get(key, None)
                if value is not None:
                    check_tensor(value, f"TeacherLabeler input {key!r} (noise key)", kind="int")

    # -- noise ---------------------------------------------------------------------------
    def _context_ids(self, flat: TensorDictBase) -> list[tuple[int, int]]:
        """One ``(seed, chunk_index)`` noise key per context."""
        seeds = flat.get(self.seed_key, None)
        index = flat.get(self.index_key, None)
        if seeds is not None and index is not None:
            s = seeds.reshape(flat.shape[0], -1)[:, 0].tolist()
            i = index.reshape(flat.shape[0], -1)[:, 0].tolist()
            return [(int(a), int(b)) for a, b in zip(s, i)]
        # No identifiers: hash the context itself (bitwise), so equal contexts get equal noise.
        ids = []
        keys = [k for k in self.teacher.in_keys if k in flat.keys(True)]
        for n in range(flat.shape[0]):
            h = hashlib.sha256()
            for k in keys:
                h.update(flat.get(k)[n].detach().cpu().contiguous().numpy().tobytes())
            ids.append((int.from_bytes(h.digest()[:7], "little"), -1))
        return ids

    def teacher_noise(self, flat: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """The locked ``(video, action)`` noise for each context of a flat batch."""
        shapes = self.teacher.noise_shapes
        kv, ka = self.teacher.keys.noise_video, self.teacher.keys.noise_action
        vids, acts = [], []
        for seed, idx in self._context_ids(flat):
            vids.append(
                self.noise_bank.noise(
                    seed=seed, role="teacher_video", chunk_index=idx, shape=shapes[kv]
                )
            )
            acts.append(
                self.noise_bank.noise(
                    seed=seed, role="teacher_action", chunk_index=idx, shape=shapes[ka]
                )
            )
        dev = self.teacher.action_mean.device
        return torch.stack(vids).to(dev), torch.stack(acts).to(dev)

    # -- labelling ----------------------------------------------------------------------
    @torch.no_grad()
    def label(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the teacher labels into ``tensordict`` (any batch shape) and return it."""
        keys = tensordict.keys(True)
        if not self.overwrite and self.video_label_key in keys and self.action_label_key in keys:
            return tensordict
        self.check_input(tensordict)
        lead = tensordict.batch_size
        flat = tensordict.reshape(-1) if len(lead) != 1 else tensordict
        if len(lead) == 0:
            flat = tensordict.unsqueeze(0)
        parts = [flat[s : s + self.batch_size] for s in range(0, flat.shape[0], self.batch_size)]
        plans, chunks = zip(*self._label_parts(parts))
        plan = torch.cat(plans).reshape(*lead, *plans[0].shape[1:])
        chunk = torch.cat(chunks).reshape(*lead, *chunks[0].shape[1:])
        tensordict.set(self.video_label_key, plan.to(tensordict.device or plan.device))
        tensordict.set(self.action_label_key, chunk.to(tensordict.device or chunk.device))
        return tensordict

    def _label_parts(self, parts: list[TensorDictBase]) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """``(z_T, a_T)`` of each part, in order (a pool runs them on its actors)."""
        return [self._label_part(part) for part in parts]

    @torch.no_grad()
    def _label_part(self, part: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(z_T, a_T)`` of one flat part of at most ``batch_size`` contexts (one teacher call).

        A label is a function of the part's entries and the noise they name, nothing else.
        """
        ctx = part.select(*self.teacher.in_keys, strict=True).clone(False)
        if self.noise == "shared":
            dev = self.teacher.action_mean.device
            eps_v = part.get(self.video_noise_key).to(dev)
            eps_a = part.get(self.action_noise_key).to(dev)
        else:
            eps_v, eps_a = self.teacher_noise(part)
        if self.noise_scale != 1.0:
            eps_v, eps_a = eps_v * self.noise_scale, eps_a * self.noise_scale
        self.teacher.plan_video(ctx, num_steps=self.video_steps, noise=eps_v)
        plan = ctx.get(self.teacher.keys.video_plan)  # z_T, before any swap
        if self.mode == "exact_condition":
            ctx.set(self.teacher.keys.video_plan, part.get(self.student_plan_key))
        self.teacher.act(ctx, num_steps=self.action_steps, noise=eps_a)
        return plan, ctx.get(self.teacher.keys.action_chunk)

    def close(self) -> None:
        """Release what the labeller holds (nothing here; a pool stops its actors)."""

    # -- Transform API ------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.label(tensordict)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self.label(next_tensordict)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Reading from a buffer that labelled on write: labels are already stored.
        return tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self.label(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        c = self.teacher.config
        shape = observation_spec.shape
        observation_spec.set(
            self.video_label_key,
            Unbounded(shape=(*shape, c.plan_frames, *c.latent_shape), dtype=torch.float32),
        )
        observation_spec.set(
            self.action_label_key,
            Unbounded(shape=(*shape, c.chunk, c.action_dim), dtype=torch.float32),
        )
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(mode={self.mode!r}, noise={self.noise!r}, "
            f"batch_size={self.batch_size}, noise_bank={self.noise_bank!r}"
            + (f", noise_scale={self.noise_scale:g})" if self.noise_scale != 1.0 else ")")
        )
