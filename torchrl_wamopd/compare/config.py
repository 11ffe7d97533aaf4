"""The configuration of a comparison run and its budget helpers.

:class:`CompareConfig` says what :func:`~torchrl_wamopd.compare.run_comparison`
does; a rerun into the same output folder must match it (except the fields in
``runner._FREE``). It holds the OPD run as an :class:`~torchrl_wamopd.trainers.OPDConfig`
section (``opd``, resolved from a named recipe), the two PPO baselines as
:class:`~torchrl_wamopd.baselines.StudentPPOConfig` / :class:`~torchrl_wamopd.baselines.PPOConfig`
sections and the budgets as :class:`CompareTraining`. :func:`log_budgets` spaces the
PPO-from-scratch budgets. Flat configs of the earlier layout load through
:mod:`~torchrl_wamopd.compare.config_legacy`.

Examples:
    >>> from torchrl_wamopd.compare.config import DEFAULT_METHODS, METHODS, CompareConfig
    >>> CompareConfig().methods == DEFAULT_METHODS, set(DEFAULT_METHODS) < set(METHODS)
    (True, True)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace

from torchrl_wamopd.baselines.ppo_config import PPOConfig, StudentPPOConfig
from torchrl_wamopd.compare.config_legacy import FLAT_FIELDS, nest_flat_fields
from torchrl_wamopd.trainers.config import OPD_RECIPES, JsonConfig, OPDConfig, recipe_trajectories
from torchrl_wamopd.utils.checks import check_int, check_seed

__all__ = [
    "COMPARE_OPD",
    "CONFIG_SCHEMA",
    "DEFAULT_METHODS",
    "METHODS",
    "OFF_POLICY_METHODS",
    "CompareConfig",
    "CompareTraining",
    "log_budgets",
]

#: The ``schema`` a :class:`CompareConfig`'s JSON form records (flat files have none).
CONFIG_SCHEMA = "torchrl_wamopd.compare_config/v2"
#: Off-policy distillation: ``opd_iterative`` with the labelled contexts taken from the
#: teacher's roll-outs / from motion-planner demonstrations (``OPDConfig.collect.context_source``).
OFF_POLICY_METHODS = {"off_policy_teacher": "teacher", "off_policy_demos": "demos"}
#: The methods a comparison can run, in report order.
METHODS = ("opd_fixed", "opd_iterative", "opd_action_only", "opd_joint", *OFF_POLICY_METHODS,
           "distill_then_finetune", "ppo_student", "ppo_scratch")  # fmt: skip
#: The methods a comparison runs unless ``methods`` names others.
DEFAULT_METHODS = ("opd_fixed", "opd_iterative", "ppo_student", "ppo_scratch")
#: The ``opd`` section without ``opd_recipe``: ``OPDConfig`` fields over its defaults (the
#: paper's package) for iterative rounds of 1 epoch with exponential DAgger mixing.
COMPARE_OPD = {"mode": "iterative", "epochs": 1, "beta_schedule": "exponential",
               "beta0": 0.5, "beta_decay": 0.5}  # fmt: skip
#: Epochs over ``opd_fixed``'s package when the ``opd`` section is iterative (the paper's).
PAPER_FIXED_EPOCHS = 3
#: ``OPDConfig`` fields only an iterative run has (``opd_fixed`` takes their defaults).
_ITERATIVE = ("rounds", "aggregate", "beta_schedule", "beta0", "beta_decay")
#: The comparison's default PPO sections (the runs' budgets and cadence are set per point).
_STUDENT_PPO = {"reward": "dense"}
_SCRATCH_PPO = {"num_workers": 1}


def log_budgets(max_frames: int, points: int, *, step: int) -> list[int]:
    """``points`` log-spaced budgets up to ``max_frames``, rounded up to multiples of ``step``.

    Args:
        max_frames: the largest budget (rounded up to a multiple of ``step``).
        points: how many budgets (duplicates after rounding are dropped).

    Keyword Args:
        step: the granularity (a PPO batch).

    Returns:
        Increasing budgets, the first ``step``, the last ``>= max_frames``.

    Examples:
        >>> log_budgets(100_000, 5, step=2000)
        [2000, 6000, 16000, 38000, 100000]
        >>> log_budgets(400, 3, step=200)
        [200, 400]
    """
    if max_frames < 1 or points < 1 or step < 1:
        raise ValueError(f"need max_frames, points, step >= 1, got {max_frames}, {points}, {step}")
    top = math.ceil(max_frames / step)
    if points == 1 or top == 1:
        return [top * step]
    out = []
    for i in range(points):
        x = top ** (i / (points - 1))
        out.append(max(1, math.ceil(round(x, 9))) * step)
    return sorted(set(out))


@dataclass(kw_only=True)
class CompareTraining:
    """How long every method trains, and on how many threads.

    Attributes:
        wam_budgets: training env-step budgets of the OPD methods (but ``opd_fixed``)
            and ``ppo_student``, each rounded up to whole OPD rounds (``opd.contexts x H``
            env steps).
        ppo_budgets: env-step budgets of ``ppo_scratch``; empty: ``ppo_points``
            log-spaced up to ``ppo_scratch.total_frames`` (:func:`log_budgets`).
        ppo_points: see ``ppo_budgets``.
        opd_fixed_epochs: epochs over ``opd_fixed``'s one package; ``None``: the
            ``opd`` section's own epochs when it is a fixed package (the default
            recipe's 10), else the paper's 3.
        num_threads: torch intra-op threads during the run (``None``: leave).

    Examples:
        >>> CompareTraining(wam_budgets=[64]).wam_budgets
        (64,)
    """

    wam_budgets: tuple[int, ...] = (1280, 3840, 12800)
    ppo_budgets: tuple[int, ...] = ()
    ppo_points: int = 5
    opd_fixed_epochs: int | None = None
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        n = type(self).__name__
        for name in ("wam_budgets", "ppo_budgets"):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
                raise TypeError(f"{n}.{name} must be a list of env-step budgets, got {value!r}")
            setattr(self, name, tuple(check_int(b, f"{n}.{name} entry", low=1) for b in value))
        check_int(self.ppo_points, f"{n}.ppo_points", low=1)
        for name in ("opd_fixed_epochs", "num_threads"):
            if getattr(self, name) is not None:
                check_int(getattr(self, name), f"{n}.{name}", low=1)


def _section(owner: str, name: str, cls: type, value, base: dict):
    """A section given as an instance, or as a mapping of its fields over ``base``."""
    if isinstance(value, cls):
        return value
    if value is not None and not isinstance(value, Mapping):
        raise TypeError(f"{owner}.{name} must be a {cls.__name__} or a mapping, got {value!r}")
    data = {**base, **(value or {})}
    try:
        return cls.from_dict(data) if hasattr(cls, "from_dict") else cls(**data)
    except (KeyError, TypeError, ValueError) as err:
        raise type(err)(f"{owner}.{name}: {err}") from err


@dataclass(kw_only=True)
class CompareConfig(JsonConfig):
    """What a comparison run does; a rerun into the same folder must match it.

    Attributes:
        task: ManiSkill task with a release (``Release.load(task)``); the sections'
            ``task`` is this.
        release: a release folder instead of the task's packaged one.
        num_seeds, first_seed: held-out scene seeds
            ``EVAL_SEED_BASE + first_seed + i``, ``i < num_seeds``.
        banks: locked noise banks (units = seeds x banks).
        max_macro_steps: evaluation episode length in macro-steps (PPO from
            scratch gets the same number of control steps); ``None``: the
            release's horizon (:func:`~torchrl_wamopd.releases.release_horizon`).
        methods: which of :data:`METHODS` to run (default :data:`DEFAULT_METHODS`).
            ``off_policy_teacher`` / ``off_policy_demos`` are off-policy distillation:
            the recipe's run (``opd_iterative``'s; ``opd_fixed``'s when the ``opd``
            section is a fixed package, as the default recipe is) with its contexts from
            the teacher's closed-loop roll-outs / from fresh motion-planner
            demonstrations; ``opd_action_only`` / ``opd_joint`` are that run with the
            action loss only / with the joint video + action loss
            (``OPDConfig.loss.action_only`` True / False): the arm of the
            action-only-vs-joint question the recipe is not (the default recipe is
            action-only, so with it the other arm is ``opd_joint``; naming the arm the
            recipe already runs is refused);
            ``distill_then_finetune`` runs OPD for the first half of each budget's
            rounds, then PPO post-training from its selected adapters for the rest of
            the budget's env steps.
        train_seeds: every method trains once per seed (the sections' ``seed`` is each in
            turn); the report gives per-seed rows and, with several, their mean against
            the released student.
        training: budgets and threads (:class:`CompareTraining`; a mapping: its fields).
        opd_recipe: the named OPD recipe (``"default"`` or ``"paper"``,
            :data:`~torchrl_wamopd.trainers.OPD_RECIPES`) under the ``opd`` section;
            ``None``: :data:`COMPARE_OPD`.
        opd: the OPD run of every OPD method (an ``OPDConfig``, or a mapping of
            ``OPDConfig`` fields over the recipe). ``opd_iterative`` runs as many rounds
            as the largest budget needs, ``opd_fixed`` one package of its contexts
            without beta mixing (with ``opd_recipe="default"``, ``opd_fixed`` is the
            default recipe exactly). Its trajectories are whole evaluation episodes: where ``contexts``
            is not ``num_trajectories x`` the horizon, they become the fewest whole
            episodes holding ``contexts``, unless they are the recipe's own. Screening seeds ``()``: no
            checkpoint selection (the screening roll-outs count as env steps).
        ppo_student: PPO post-training of the student (a ``StudentPPOConfig`` or a
            mapping over the comparison's: dense reward); its budgets, horizon, batch
            (one OPD round, a minibatch per 40 contexts) and cadence are set per point.
        ppo_scratch: PPO from scratch (a ``PPOConfig`` or a mapping over the
            comparison's: one worker); ``total_frames`` is the largest log-spaced budget.
        eval_workers: evaluation worker processes (1: in this process); the per-unit
            outcomes are the same for any number.
        cache_dir: an :class:`~torchrl_wamopd.evaluation.cache.OutcomeCache` folder for
            the teacher's and the released student's outcomes (shared with
            ``wamopd eval --cache`` and with other comparisons); ``None``: evaluate them
            in every run.

    Examples:
        >>> cfg = CompareConfig(training={"wam_budgets": (1000, 4000), "ppo_points": 3},
        ...                     ppo_scratch={"total_frames": 20_000})
        >>> cfg.wam_rounds(chunk=8), cfg.scratch_budgets()
        ([1, 4], [2000, 8000, 20000])
        >>> CompareConfig.from_dict(cfg.to_dict()) == cfg, cfg.to_dict()["schema"]
        (True, 'torchrl_wamopd.compare_config/v2')
        >>> old = CompareConfig.from_dict({"opd_contexts": 8, "opd_trajectories": 2})
        >>> old.opd.contexts, old.opd.num_trajectories, old.opd.epochs
        (8, 2, 1)
    """

    task: str = "PushCube-v1"
    release: str | None = None
    num_seeds: int = 10
    first_seed: int = 0
    banks: tuple[int, ...] = (0, 1)
    max_macro_steps: int | None = None
    methods: tuple[str, ...] = DEFAULT_METHODS
    train_seeds: tuple[int, ...] = (0,)
    training: CompareTraining = field(default_factory=CompareTraining)
    opd_recipe: str | None = None
    opd: OPDConfig | None = None
    ppo_student: StudentPPOConfig | None = None
    ppo_scratch: PPOConfig | None = None
    eval_workers: int = 1
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        n = type(self).__name__
        for name in ("banks", "methods"):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
                raise TypeError(f"{n}.{name} must be a list, got {value!r}")
        self.banks = tuple(check_int(b, f"{n}.banks[{i}]", low=0) for i, b in enumerate(self.banks))
        if not self.banks or len(set(self.banks)) != len(self.banks):
            raise ValueError(f"{n}.banks must be distinct noise bank ids, got {list(self.banks)}")
        self.methods = tuple(self.methods)
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"{n}.methods: unknown methods {unknown}; known: {list(METHODS)}")
        if len(set(self.methods)) != len(self.methods):  # none: the references only
            raise ValueError(
                f"{n}.methods must name each method once, got {list(self.methods)}"
                f"; known: {list(METHODS)}"
            )
        if isinstance(self.train_seeds, int) or not self.train_seeds:
            raise ValueError(f"{n}.train_seeds must be a non-empty list of seeds")
        self.train_seeds = tuple(check_seed(s, f"{n}.train_seeds entry") for s in self.train_seeds)
        if len(set(self.train_seeds)) != len(self.train_seeds):
            raise ValueError(f"{n}.train_seeds has repeats: {self.train_seeds}")
        self.num_seeds = check_int(self.num_seeds, f"{n}.num_seeds", low=1)
        self.first_seed = check_int(self.first_seed, f"{n}.first_seed", low=0)
        if self.max_macro_steps is not None:
            self.max_macro_steps = check_int(self.max_macro_steps, f"{n}.max_macro_steps", low=1)
        self.eval_workers = check_int(self.eval_workers, f"{n}.eval_workers", low=1)
        self.training = _section(n, "training", CompareTraining, self.training, {})
        if self.opd_recipe is not None and self.opd_recipe not in OPD_RECIPES:
            raise ValueError(
                f"opd_recipe {self.opd_recipe!r} is not a named recipe; known: "
                f"{sorted(OPD_RECIPES)} (any other OPD setting goes in the opd section, e.g. "
                "from an OPD recipe JSON file with --opd-config)"
            )
        seed = self.train_seeds[0]
        base = OPD_RECIPES[self.opd_recipe] if self.opd_recipe else COMPARE_OPD
        opd = _section(n, "opd", OPDConfig, self.opd, {**base, "task": self.task, "seed": seed})
        self.opd = replace(opd, task=self.task, seed=seed)
        same = "opd_action_only" if self.opd.loss.action_only else "opd_joint"
        if same in self.methods:
            kind = "action-only" if self.opd.loss.action_only else "joint"
            other = "opd_joint" if self.opd.loss.action_only else "opd_action_only"
            base = "opd_fixed" if self.opd.mode == "fixed_package" else "opd_iterative"
            raise ValueError(
                f"{n}.methods: {same!r} would repeat {base!r} (its opd section is already "
                f"{kind}, loss.action_only={self.opd.loss.action_only}); the other arm is {other!r}"
            )
        if self.opd.collect.beta_schedule == "linear":
            # a prefix of a linear schedule depends on the total number of rounds
            raise ValueError(
                f"{n}.opd.collect.beta_schedule='linear' depends on the total rounds, so the "
                "checkpoints of one run would not be the shorter runs; use 'exponential', "
                "'constant' or 'none'"
            )
        for name, cls, over in (("ppo_student", StudentPPOConfig, _STUDENT_PPO),
                                ("ppo_scratch", PPOConfig, _SCRATCH_PPO)):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, Mapping):  # fields over the comparison's section
                value = {**cls.from_dict(over).to_dict(), **value}
            sec = _section(n, name, cls, value, over)
            setattr(self, name, replace(sec, task=self.task, seed=seed))

    # --- JSON
    def to_dict(self) -> dict:
        """JSON-able: the sections nested (``opd``'s every field), ``schema`` first."""
        out = {"schema": CONFIG_SCHEMA}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if hasattr(value, "to_dict"):
                value = value.to_dict()
            elif dataclasses.is_dataclass(value):
                value = {k: list(v) if isinstance(v, tuple) else v
                         for k, v in dataclasses.asdict(value).items()}  # fmt: skip
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: Mapping) -> CompareConfig:
        """Inverse of :meth:`to_dict`; a flat config of the earlier layout loads too.

        Raises:
            KeyError: a field it does not know (named).
            ValueError: another ``schema``.
        """
        data = dict(data)
        schema = data.pop("schema", None)
        if schema is not None and schema not in cls.schema_versions():
            raise ValueError(
                f"CompareConfig schema {schema!r}; this version reads {CONFIG_SCHEMA!r}"
            )
        return super().from_dict(nest_flat_fields(data))

    @classmethod
    def schema_versions(cls) -> tuple[str, ...]:
        """The ``"schema"`` values :meth:`from_dict` reads (a file without one reads too)."""
        return (CONFIG_SCHEMA,)

    @classmethod
    def flat_keys(cls) -> tuple[str, ...]:
        """The keys besides the fields that :meth:`from_dict` reads (old flat fields, schema)."""
        return ("schema", *FLAT_FIELDS)

    # --- what the methods run
    def recipe_name(self) -> str | None:
        """The named recipe under the ``opd`` section (``None``: :data:`COMPARE_OPD`)."""
        return self.opd_recipe

    def resolved(self, card: dict) -> CompareConfig:
        """A copy with ``max_macro_steps`` from a release card and OPD's whole episodes.

        The trajectories of ``opd`` become whole episodes of the horizon unless they are
        the named recipe's own (:func:`~torchrl_wamopd.trainers.config.recipe_trajectories`).

        Examples:
            >>> c = CompareConfig().resolved({"release_config": {"max_macro_steps": 32}})
            >>> c.max_macro_steps, c.opd.num_trajectories, c.opd.contexts
            (32, 5, 160)
        """
        from torchrl_wamopd.releases import release_horizon
        from torchrl_wamopd.workflows import opd_trajectories

        horizon = int(self.max_macro_steps or release_horizon(card))
        opd = self.opd
        recipe = OPD_RECIPES[self.opd_recipe] if self.opd_recipe else {}
        pinned = recipe_trajectories(recipe, opd.contexts) == opd.num_trajectories
        if opd.contexts != opd.num_trajectories * horizon and not pinned:
            opd = replace(opd, **opd_trajectories(horizon, contexts=opd.contexts))
        return replace(self, max_macro_steps=horizon, opd=opd)

    @property
    def eval_seeds(self) -> list[int]:
        """The held-out scene seeds."""
        from torchrl_wamopd.workflows import EVAL_SEED_BASE

        base = EVAL_SEED_BASE + self.first_seed
        return list(range(base, base + self.num_seeds))

    def round_env_steps(self, chunk: int) -> int:
        """Env steps of one OPD package / round: ``opd.contexts x chunk``."""
        return self.opd.contexts * int(chunk)

    def wam_rounds(self, chunk: int) -> list[int]:
        """The budgets of ``opd_iterative`` / ``ppo_student`` in whole OPD rounds."""
        r = self.round_env_steps(chunk)
        return sorted({max(1, math.ceil(b / r)) for b in self.training.wam_budgets})

    def scratch_budgets(self) -> list[int]:
        """The budgets of ``ppo_scratch`` (whole PPO batches)."""
        step, t = self.ppo_scratch.frames_per_batch, self.training
        if t.ppo_budgets:
            return sorted({math.ceil(b / step) * step for b in t.ppo_budgets})
        return log_budgets(self.ppo_scratch.total_frames, t.ppo_points, step=step)

    def opd_config(self, mode: str, rounds: int = 1, *, context_source: str | None = None,
                   seed: int | None = None, **fields) -> OPDConfig:  # fmt: skip
        """The :class:`~torchrl_wamopd.trainers.OPDConfig` of an OPD method.

        Args:
            mode: ``"fixed_package"`` (one package, the iterative fields at their
                defaults, ``training.opd_fixed_epochs`` epochs) or ``"iterative"``.
            rounds: iterative rounds.

        Keyword Args:
            context_source: ``"student"`` (OPD), ``"teacher"`` or ``"demos"``; ``None``:
                the section's.
            seed: the training seed (``None``: the first of ``train_seeds``).
            **fields: other ``OPDConfig`` fields over the section's (``action_only``).

        Examples:
            >>> c = CompareConfig(opd={"num_trajectories": 2}).opd_config(
            ...     "iterative", 3, context_source="teacher")
            >>> c.rounds, c.collect.context_source, c.epochs
            (3, 'teacher', 1)
            >>> CompareConfig().opd_config("fixed_package").epochs
            3
        """
        o = self.opd
        if mode == "fixed_package":
            default = OPDConfig().flat_dict()
            reset = {k: default[k] for k in _ITERATIVE}
            epochs = self.training.opd_fixed_epochs or (
                o.epochs if o.mode == "fixed_package" else PAPER_FIXED_EPOCHS
            )
            o = replace(o, mode="fixed_package", **reset, epochs=epochs)
        elif mode == "iterative":
            o = replace(o, mode="iterative", rounds=int(rounds))
        else:
            raise ValueError(f"mode must be 'fixed_package' or 'iterative', got {mode!r}")
        if context_source is not None:
            fields["context_source"] = context_source
        return replace(o, seed=self.train_seeds[0] if seed is None else int(seed), **fields)

    def student_ppo_config(self, macro_frames: int, *, seed: int | None = None, **fields):
        """The :class:`~torchrl_wamopd.baselines.StudentPPOConfig` of a ``ppo_student`` run.

        Budgets in macro-steps (``budget_unit="macro_steps"``): one batch is one OPD
        round of contexts, a minibatch per 40 of them; ``fields`` go over (e.g.
        ``init_adapters``).
        """
        s, c = self.ppo_student, self.opd.contexts
        update = replace(s.update, num_minibatches=max(1, c // 40))
        run = replace(s.run, eval_every=0, eval_episodes=0, checkpoint_every=1,
                      num_threads=self.training.num_threads)  # fmt: skip
        return replace(s, max_macro_steps=self.max_macro_steps, total_frames=int(macro_frames),
                       frames_per_batch=c, update=update, run=run, eval_at_start=False,
                       seed=self.train_seeds[0] if seed is None else int(seed),
                       **fields)  # fmt: skip

    def scratch_ppo_config(self, frames: int, *, seed: int | None = None):
        """The :class:`~torchrl_wamopd.baselines.PPOConfig` of a ``ppo_scratch`` run."""
        s = self.ppo_scratch
        update = replace(s.update, num_minibatches=min(s.update.num_minibatches,
                                                       s.frames_per_batch))  # fmt: skip
        run = replace(s.run, eval_every=0, eval_episodes=0, checkpoint_every=10**9,
                      num_threads=self.training.num_threads)  # fmt: skip
        return replace(s, total_frames=int(frames), num_workers=1, update=update, run=run,
                       seed=self.train_seeds[0] if seed is None else int(seed))  # fmt: skip
