"""On-policy disagreement: how far the student's own decisions are from the teacher's.

Success counts are coarse (a unit is one bit) and, at tens of units, mostly noise.
The quantity OPD actually minimises is the student's distance to the teacher *on
the contexts the student itself visits*. :func:`on_policy_disagreement` measures it
directly:

1. roll the student out closed loop (a :class:`~torchrl_wamopd.modules.WAMPolicy`
   on each scene seed x noise bank, the bank's locked noise, exactly as
   :func:`~torchrl_wamopd.evaluation.paired_evaluate` runs it);
2. at every macro-step context it visited, ask the frozen teacher (its own sampler,
   plan then act, via :class:`~torchrl_wamopd.transforms.TeacherLabeler`) for
   ``K`` draws;
3. report the normalised action MSE between the student's executed chunk and the
   teacher's mean chunk (model action space, ``teacher.normalize_action``: one fixed
   yardstick for every student checkpoint), and the plan MSE between the student's
   plan and the teacher's mean plan (latent space).

With ``teacher_noise="independent"`` the ``K`` draws are the teacher's own locked
noise; their mean still carries ``1/K`` of the teacher's spread, which is reported
(``action_floor``) so a reader can see how much of the MSE no student can remove.
The spread itself (``action_spread``) sets the level of a student that draws exactly
like the teacher: ``spread x (1 + 1/K)`` (:attr:`OnPolicyDisagreement.teacher_level`).
Where the teacher's draws differ a lot (a plan-reading, video-first teacher), that level
can sit above the released student's number, and the metric then rewards a student
that collapses to the teacher's mean, not one that acts like it; compare with
``teacher_noise="shared"`` there.
With ``teacher_noise="shared"`` the teacher starts from the very noise the student
consumed (``K = 1``); the teacher against itself then disagrees by exactly zero.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_wamopd.modules import LockedNoiseBank, WAMPolicy, WorldActionModel
from torchrl_wamopd.transforms.teacher_labeler import TeacherLabeler

__all__ = ["OnPolicyDisagreement", "disagreement_from_contexts", "on_policy_disagreement"]

_TEACHER_NOISE = ("independent", "shared")


@dataclass
class OnPolicyDisagreement:
    """Result of :func:`on_policy_disagreement` (plain data; :meth:`to_dict` is JSON-ready).

    Attributes:
        action: mean over contexts of the normalised action MSE (student chunk vs the
            teacher's mean chunk).
        plan: mean over contexts of the plan MSE (latent space).
        num_contexts: macro-step contexts the student visited.
        per_context_action / per_context_plan: the per-context MSEs, in ``contexts`` order.
        contexts: ``(seed, bank, macro_step)`` of each context.
        action_floor: mean over contexts of the teacher's per-dimension variance across
            draws divided by ``K`` (the part of ``action`` due to averaging only ``K``
            draws); ``None`` when ``K = 1``.
        action_spread: mean over contexts of the teacher's per-dimension variance across
            its ``K`` draws (unbiased; ``K x action_floor``); ``None`` when ``K = 1``.
        success_rate: the student's success over the roll-out units.
        num_teacher_draws: ``K``.
        teacher_noise: ``"independent"`` or ``"shared"``.
        result: the student roll-outs' ``PairedResult`` (per-unit success, progress,
            macro-steps), so one roll-out serves both screening and disagreement; not
            part of :meth:`to_dict`.

    Examples:
        >>> d = OnPolicyDisagreement(action=0.5, plan=2.0, num_contexts=2)
        >>> d.to_dict()["action"], d.num_contexts
        (0.5, 2)
    """

    action: float
    plan: float
    num_contexts: int
    per_context_action: list[float] = field(default_factory=list)
    per_context_plan: list[float] = field(default_factory=list)
    contexts: list[tuple[int, Any, int]] = field(default_factory=list)
    action_floor: float | None = None
    action_spread: float | None = None
    success_rate: float | None = None
    num_teacher_draws: int = 1
    teacher_noise: str = "independent"
    result: Any = field(default=None, repr=False, compare=False)

    @property
    def teacher_level(self) -> float | None:
        """The ``action`` expected of a student that draws exactly like the teacher.

        ``action_spread x (1 + 1/K)`` on these contexts (``None`` when ``K = 1``): an
        independent draw's spread plus what the ``K``-draw mean leaves.

        Examples:
            >>> OnPolicyDisagreement(action=0.01, plan=0.0, num_contexts=1,
            ...                      action_spread=0.008, num_teacher_draws=4).teacher_level
            0.01
        """
        if self.action_spread is None:
            return None
        return self.action_spread * (1 + 1 / self.num_teacher_draws)

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict (contexts as lists; without ``result``)."""
        d = asdict(replace(self, result=None))
        d.pop("result")
        d["contexts"] = [list(c) for c in self.contexts]
        return d


def _model(module: Any, name: str) -> WorldActionModel:
    if isinstance(module, WAMPolicy):
        return module.model
    if isinstance(module, WorldActionModel):
        return module
    raise TypeError(
        f"{name} must be a WorldActionModel or a WAMPolicy, got {type(module).__name__}"
    )


@torch.no_grad()
def disagreement_from_contexts(
    teacher: WorldActionModel,
    contexts: TensorDictBase,
    *,
    num_teacher_draws: int = 4,
    teacher_noise: str = "independent",
    teacher_seed: int = 0,
    batch_size: int = 64,
    video_steps: int | None = None,
    action_steps: int | None = None,
) -> dict[str, Any]:
    """Per-context disagreement of stored student decisions with the teacher's mean.

    Args:
        teacher: the teacher :class:`~torchrl_wamopd.modules.WorldActionModel`.
        contexts: ``[N]`` TensorDict with the teacher's history keys, the student's
            ``"video_plan"`` and ``"action_chunk"`` (env units), and, with
            ``teacher_noise="shared"``, the ``("noise", ...)`` entries it consumed.

    Keyword Args:
        num_teacher_draws: ``K`` (must be 1 with ``"shared"``).
        teacher_noise: ``"independent"`` (draw ``k`` comes from
            ``LockedNoiseBank(f"on_policy_disagreement/{teacher_seed}", k)``, keyed by a
            digest of the context) or ``"shared"`` (the stored student noise).
        teacher_seed: seeds the independent draws.
        batch_size, video_steps, action_steps: passed to
            :class:`~torchrl_wamopd.transforms.TeacherLabeler`.

    Returns:
        ``{"action": [N], "plan": [N], "action_floor": [N] or None,
        "action_spread": [N] or None}`` tensors.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2,
        ...     action_dim=3, latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> teacher = WorldActionModel(cfg, sampler="euler", video_steps=2, action_steps=2)
        >>> ctx = TensorDict({("history", "latents"): torch.randn(3, 2, 2, 4, 4),
        ...     ("history", "actions"): torch.zeros(3, 2, 2, 3),
        ...     ("history", "mask"): torch.ones(3, 2, dtype=torch.bool),
        ...     "proprio": torch.randn(3, 4), "task_cond": torch.randn(3, 3)}, [3])
        >>> ctx = teacher(ctx)  # the teacher as its own student: plan, chunk and noise
        >>> d = disagreement_from_contexts(teacher, ctx, num_teacher_draws=1, teacher_noise="shared")
        >>> d["action"].tolist(), d["plan"].tolist()
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    """
    if teacher_noise not in _TEACHER_NOISE:
        raise ValueError(f"teacher_noise must be one of {_TEACHER_NOISE}, got {teacher_noise!r}")
    if isinstance(num_teacher_draws, bool) or not isinstance(num_teacher_draws, int):
        raise TypeError(f"num_teacher_draws must be an int, got {num_teacher_draws!r}")
    if num_teacher_draws < 1:
        raise ValueError(f"num_teacher_draws must be >= 1, got {num_teacher_draws}")
    if teacher_noise == "shared" and num_teacher_draws != 1:
        raise ValueError(
            "teacher_noise='shared' gives one teacher draw per context (the student's own "
            f"noise); num_teacher_draws must be 1, got {num_teacher_draws}"
        )
    if contexts.ndim != 1:
        raise ValueError(f"contexts must be a [N] TensorDict, got batch {tuple(contexts.shape)}")
    k = teacher.keys
    for key in (k.video_plan, k.action_chunk):
        if key not in contexts.keys(True):
            raise KeyError(f"contexts need the student's {key!r} (what WAMPolicy writes)")
    keep = list(teacher.in_keys)
    if teacher_noise == "shared":
        keep += [k.noise_video, k.noise_action]
    base = contexts.select(*keep, strict=False)
    draws_a, draws_z = [], []
    for d in range(num_teacher_draws):
        if teacher_noise == "shared":
            lab = TeacherLabeler(teacher, noise="shared", batch_size=batch_size,
                                 video_steps=video_steps, action_steps=action_steps)  # fmt: skip
        else:
            bank = LockedNoiseBank(f"on_policy_disagreement/{int(teacher_seed)}", d)
            lab = TeacherLabeler(teacher, noise_bank=bank, batch_size=batch_size,
                                 video_steps=video_steps, action_steps=action_steps)  # fmt: skip
        out = lab.label(base.clone(False))
        draws_a.append(teacher.normalize_action(out.get(lab.action_label_key)))
        draws_z.append(out.get(lab.video_label_key))
    a_t = torch.stack(draws_a)  # [K, N, H, A]
    z_t = torch.stack(draws_z)  # [K, N, F, C, h, w]
    a_s = teacher.normalize_action(contexts.get(k.action_chunk).to(a_t))
    z_s = contexts.get(k.video_plan).to(z_t)
    n = a_s.shape[0]
    action = (a_s - a_t.mean(0)).pow(2).reshape(n, -1).mean(1)
    plan = (z_s - z_t.mean(0)).pow(2).reshape(n, -1).mean(1)
    floor = spread = None
    if num_teacher_draws > 1:
        spread = a_t.var(0, unbiased=True).reshape(n, -1).mean(1)
        floor = spread / num_teacher_draws
    return {"action": action, "plan": plan, "action_floor": floor, "action_spread": spread}


def on_policy_disagreement(
    student: WorldActionModel | WAMPolicy,
    teacher: WorldActionModel,
    env_fn: Callable[[], Any],
    seeds: Sequence[int],
    *,
    banks: Sequence[Any] = (0,),
    num_teacher_draws: int = 4,
    teacher_noise: str = "independent",
    teacher_seed: int = 0,
    max_macro_steps: int | None = None,
    task: str | None = None,
    batch_size: int = 64,
    video_steps: int | None = None,
    action_steps: int | None = None,
    close_envs: bool = True,
    progress_bar: bool = False,
) -> OnPolicyDisagreement:
    """Student-vs-teacher disagreement on the student's own closed-loop contexts.

    The student runs exactly as in :func:`~torchrl_wamopd.evaluation.paired_evaluate`
    (one unit per scene seed x bank, the bank's locked noise, deterministic). Every
    macro-step context it visits is kept with the chunk it executed and the plan it
    made; the teacher then labels each context ``num_teacher_draws`` times (plan,
    then act under its own plan) and the disagreements are averaged over contexts
    (each context weighs the same; long episodes weigh more).

    Use seeds disjoint from the held-out evaluation seeds when the number selects a
    checkpoint (see :func:`~torchrl_wamopd.evaluation.select_checkpoint`).

    Args:
        student: the student :class:`~torchrl_wamopd.modules.WorldActionModel` (or its
            ``WAMPolicy``).
        teacher: the teacher model (its own sampler settings, e.g. 10 Euler steps).
        env_fn: factory of a WAM env (:func:`~torchrl_wamopd.transforms.make_wam_env`).
        seeds: scene seeds to roll out on.

    Keyword Args:
        banks: noise banks of the student's roll-outs (as in ``paired_evaluate``).
        num_teacher_draws: ``K`` teacher draws per context (1 with ``"shared"``).
        teacher_noise: ``"independent"`` or ``"shared"`` (see
            :func:`disagreement_from_contexts`).
        teacher_seed: seeds the teacher's independent draws.
        max_macro_steps: episode cap in macro-steps (``None``: until done).
        task: the task name (default: read from the env).
        batch_size, video_steps, action_steps: teacher labelling settings.
        close_envs: close the env built by ``env_fn`` at the end.
        progress_bar: show the roll-out progress bar.

    Returns:
        An :class:`OnPolicyDisagreement`.

    Examples:
        >>> d = on_policy_disagreement(student, teacher, env_fn, seeds=range(900000, 900010),
        ...                            banks=[0, 1], num_teacher_draws=4)  # doctest: +SKIP
        >>> d.action, d.plan, d.num_contexts  # doctest: +SKIP
    """
    from torchrl_wamopd.evaluation.paired import PairedSpec, paired_evaluate

    s_model = _model(student, "student")
    t_model = _model(teacher, "teacher")
    # validate before the (slow) roll-out
    if teacher_noise not in _TEACHER_NOISE:
        raise ValueError(f"teacher_noise must be one of {_TEACHER_NOISE}, got {teacher_noise!r}")
    if teacher_noise == "shared" and num_teacher_draws != 1:
        raise ValueError(
            f"teacher_noise='shared' needs num_teacher_draws=1, got {num_teacher_draws}"
        )
    if t_model.noise_shapes != s_model.noise_shapes:
        raise ValueError(
            f"student and teacher noise shapes differ ({s_model.noise_shapes} vs "
            f"{t_model.noise_shapes}): they must share the WAM config's chunk / latent shapes"
        )
    k = s_model.keys
    keep = [*s_model.in_keys, k.video_plan, k.action_chunk, k.noise_video, k.noise_action]
    captured: list[TensorDictBase] = []
    ids: list[tuple[int, Any, int]] = []

    def on_step(*, task, seed, bank, policy, macro_step, td):
        captured.append(td.select(*keep, strict=True).clone().reshape(-1))
        ids.append((int(seed), bank, int(macro_step)))

    spec = PairedSpec(
        env_fn,
        seeds=seeds,
        noise_banks=list(banks),
        max_macro_steps=max_macro_steps,
        task=task,
        progress_bar=progress_bar,
        close_envs=close_envs,
        bootstrap_resamples=1,
    )
    result = paired_evaluate({"student": WAMPolicy(s_model)}, spec, on_step=on_step)
    if not captured:
        raise ValueError("the student visited no context (no macro-step was run)")
    contexts = torch.cat(captured)
    d = disagreement_from_contexts(
        t_model,
        contexts,
        num_teacher_draws=num_teacher_draws,
        teacher_noise=teacher_noise,
        teacher_seed=teacher_seed,
        batch_size=batch_size,
        video_steps=video_steps,
        action_steps=action_steps,
    )
    return OnPolicyDisagreement(
        action=float(d["action"].mean()),
        plan=float(d["plan"].mean()),
        num_contexts=len(ids),
        per_context_action=d["action"].tolist(),
        per_context_plan=d["plan"].tolist(),
        contexts=ids,
        action_floor=None if d["action_floor"] is None else float(d["action_floor"].mean()),
        action_spread=None if d["action_spread"] is None else float(d["action_spread"].mean()),
        success_rate=result.success_rate("student"),
        num_teacher_draws=int(num_teacher_draws),
        teacher_noise=teacher_noise,
        result=result,
    )
