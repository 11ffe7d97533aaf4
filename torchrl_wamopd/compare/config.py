"""The configuration of a comparison run and its budget helpers.

:class:`CompareConfig` says what :func:`~torchrl_wamopd.compare.run_comparison`
does; a rerun into the same output folder must match it (except the fields in
``runner._FREE``). :func:`log_budgets` spaces the PPO-from-scratch budgets.

Examples:
    >>> from torchrl_wamopd.compare.config import DEFAULT_METHODS, METHODS, CompareConfig
    >>> CompareConfig().methods == DEFAULT_METHODS, set(DEFAULT_METHODS) < set(METHODS)
    (True, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from torchrl_wamopd.trainers.config import JsonConfig
from torchrl_wamopd.utils.checks import screening_seeds

__all__ = ["DEFAULT_METHODS", "METHODS", "OFF_POLICY_METHODS", "CompareConfig", "log_budgets"]

#: Off-policy distillation: ``opd_iterative`` with the labelled contexts taken from the
#: teacher's roll-outs / from motion-planner demonstrations (``OPDConfig.context_source``).
OFF_POLICY_METHODS = {"off_policy_teacher": "teacher", "off_policy_demos": "demos"}
#: The methods a comparison can run, in report order.
METHODS = ("opd_fixed", "opd_iterative", *OFF_POLICY_METHODS, "ppo_student", "ppo_scratch")
#: The methods a comparison runs unless ``methods`` names others.
DEFAULT_METHODS = ("opd_fixed", "opd_iterative", "ppo_student", "ppo_scratch")
#: The fields an ``opd_recipe`` replaces (they must stay at their defaults beside one).
_RECIPE_FIELDS = ("opd_contexts", "opd_epochs", "opd_batch_size", "opd_lr", "iterative_epochs",
                  "iterative_beta_schedule", "iterative_beta0", "iterative_beta_decay")  # fmt: skip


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


@dataclass
class CompareConfig(JsonConfig):
    """What a comparison run does; a rerun into the same folder must match it.

    Attributes:
        task: ManiSkill task with a release (``Release.load(task)``).
        release: a release folder instead of the task's packaged one.
        num_seeds, first_seed: held-out scene seeds
            ``EVAL_SEED_BASE + first_seed + i``, ``i < num_seeds``.
        banks: locked noise banks (units = seeds x banks).
        max_macro_steps: evaluation episode length in macro-steps (PPO from
            scratch gets the same number of control steps); ``None``: the
            release's horizon (:func:`~torchrl_wamopd.releases.release_horizon`).
        methods: which of :data:`METHODS` to run (default :data:`DEFAULT_METHODS`).
            ``off_policy_teacher`` / ``off_policy_demos`` are off-policy distillation:
            ``opd_iterative``'s run (adapters, optimiser, teacher, labels per round,
            selection) with its contexts from the teacher's closed-loop roll-outs /
            from fresh motion-planner demonstrations; their env steps are the control
            steps the simulator ran to produce the contexts.
        wam_budgets: training env-step budgets of ``opd_iterative``, the off-policy
            methods and ``ppo_student``, each rounded up to whole OPD rounds
            (``opd_contexts x H`` env steps).
        opd_trajectories, opd_contexts, opd_epochs, opd_batch_size, opd_lr: the OPD
            recipe (paper: 8, 160, 3, 4, 2e-5); contexts / trajectories is the
            collection episode length in macro-steps. ``opd_trajectories=None``:
            ``opd_contexts // max_macro_steps`` (8 at the usual horizon of 20), as
            :func:`~torchrl_wamopd.workflows.quickstart` does.
        opd_recipe: a named OPD recipe (``"default"`` or ``"paper"``,
            :data:`~torchrl_wamopd.trainers.OPD_RECIPES`) instead of the ``opd_*`` /
            ``iterative_*`` fields, which must then stay at their defaults. Its fields
            (contexts, lr, epochs, batch, DAgger beta, label noise and draws, acting
            temperature, ...) drive every OPD method; ``opd_fixed`` takes them as one
            package without beta mixing, ``opd_iterative`` runs as many rounds as the
            largest budget needs. ``None``: the ``opd_*`` fields.
        opd_overrides: ``OPDConfig`` fields over ``opd_recipe`` (``"default"`` when
            that is ``None``), e.g. the content of an OPD recipe JSON file (``wamopd
            compare --opd-config FILE``). ``None``: none.
        opd_screen: select OPD checkpoints on the screening seeds (paper recipe);
            the screening roll-outs count as env steps.
        opd_screening_scenes: screening scenes per OPD run (the first of
            ``OPDConfig``'s screening seeds, 900000 + i; each on OPD's screening
            banks). Below 10 the selection rule ranks by disagreement alone.
        opd_calibration_trajectories: OPD calibration trajectories (selection tie-break).
        iterative_epochs, iterative_beta_schedule, iterative_beta0, iterative_beta_decay:
            per-round epochs and DAgger mixing of ``opd_iterative``.
        ppo_student_reward: ``"dense"`` or ``"sparse"`` reward of ``ppo_student``.
        ppo_student_lr: its adapter / log-std learning rate.
        ppo_budgets: env-step budgets of ``ppo_scratch``; empty: ``ppo_points``
            log-spaced up to ``ppo_frames`` (:func:`log_budgets`).
        ppo_frames, ppo_points: see ``ppo_budgets``.
        ppo_frames_per_batch, ppo_num_minibatches: PPO-from-scratch batch
            (budgets are rounded up to whole batches).
        seed: seeds every training run.
        num_threads: torch intra-op threads during the run (``None``: leave).
        eval_workers: evaluation worker processes (1: in this process); the per-unit
            outcomes are the same for any number.
        cache_dir: an :class:`~torchrl_wamopd.evaluation.cache.OutcomeCache` folder for
            the teacher's and the released student's outcomes (shared with
            ``wamopd eval --cache`` and with other comparisons, e.g. of other
            training seeds); ``None``: evaluate them in every run.

    Examples:
        >>> cfg = CompareConfig(wam_budgets=(1000, 4000), ppo_frames=20_000, ppo_points=3)
        >>> cfg.wam_rounds(chunk=8), cfg.scratch_budgets()
        ([1, 4], [2000, 8000, 20000])
        >>> CompareConfig.from_dict(cfg.to_dict()) == cfg
        True
    """

    task: str = "PushCube-v1"
    release: str | None = None
    num_seeds: int = 10
    first_seed: int = 0
    banks: tuple[int, ...] = (0, 1)
    max_macro_steps: int | None = None
    methods: tuple[str, ...] = DEFAULT_METHODS
    wam_budgets: tuple[int, ...] = (1280, 3840, 12800)
    opd_trajectories: int | None = None
    opd_contexts: int = 160
    opd_epochs: int = 3
    opd_batch_size: int = 4
    opd_lr: float = 2e-5
    opd_recipe: str | None = None
    opd_overrides: dict | None = None
    opd_screen: bool = True
    opd_screening_scenes: int = 10
    opd_calibration_trajectories: int = 2
    iterative_epochs: int = 1
    iterative_beta_schedule: str = "exponential"
    iterative_beta0: float = 0.5
    iterative_beta_decay: float = 0.5
    ppo_student_reward: str = "dense"
    ppo_student_lr: float = 1e-4
    ppo_budgets: tuple[int, ...] = ()
    ppo_frames: int = 100_000
    ppo_points: int = 5
    ppo_frames_per_batch: int = 2000
    ppo_num_minibatches: int = 32
    seed: int = 0
    num_threads: int | None = 1
    eval_workers: int = 1
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        self.banks = tuple(int(b) for b in self.banks)
        self.methods = tuple(str(m) for m in self.methods)
        self.wam_budgets = tuple(int(b) for b in self.wam_budgets)
        self.ppo_budgets = tuple(int(b) for b in self.ppo_budgets)
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"unknown methods {unknown}; known: {list(METHODS)}")
        if self.opd_screening_scenes < 1:
            raise ValueError(f"opd_screening_scenes must be >= 1, got {self.opd_screening_scenes}")
        if self.num_seeds < 1 or not self.banks:
            raise ValueError("need num_seeds >= 1 and at least one bank")
        if self.max_macro_steps is not None and self.max_macro_steps < 1:
            raise ValueError(f"max_macro_steps must be >= 1, got {self.max_macro_steps}")
        if any(b < 1 for b in self.wam_budgets + self.ppo_budgets):
            raise ValueError("budgets must be >= 1 env step")
        if self.ppo_student_reward not in ("dense", "sparse"):
            raise ValueError(
                f"ppo_student_reward must be 'dense' or 'sparse', got {self.ppo_student_reward!r}"
            )
        if self.eval_workers < 1:
            raise ValueError(f"eval_workers must be >= 1, got {self.eval_workers}")
        if self.opd_overrides is not None:
            from torchrl_wamopd.trainers.config import OPDConfig

            if not isinstance(self.opd_overrides, dict):
                raise TypeError(
                    f"opd_overrides must be a dict of OPDConfig fields, got {self.opd_overrides!r}"
                )
            known = set(OPDConfig.__dataclass_fields__)
            unknown = sorted(set(self.opd_overrides) - known)
            if unknown:
                raise KeyError(f"opd_overrides: unknown OPDConfig fields {unknown}")
            self.opd_overrides = dict(self.opd_overrides)
        if self.opd_recipe is not None or self.opd_overrides is not None:
            self._check_recipe()
        if self.iterative_beta_schedule == "linear":
            # a prefix of a linear schedule depends on the total number of rounds
            raise ValueError(
                "iterative_beta_schedule='linear' depends on the total rounds, so the "
                "checkpoints of one run would not be the shorter runs; use 'exponential', "
                "'constant' or 'none'"
            )

    def _check_recipe(self) -> None:
        from torchrl_wamopd.trainers.config import OPD_RECIPES

        if self.opd_recipe is not None and self.opd_recipe not in OPD_RECIPES:
            raise ValueError(
                f"opd_recipe {self.opd_recipe!r} is not a named recipe; known: "
                f"{sorted(OPD_RECIPES)} (any other OPD setting goes in opd_overrides, e.g. "
                "from an OPD recipe JSON file with --opd-config)"
            )
        defaults = CompareConfig.__dataclass_fields__
        clash = [f for f in _RECIPE_FIELDS if getattr(self, f) != defaults[f].default]
        if clash:
            raise ValueError(
                f"opd_recipe={self.opd_recipe!r} / opd_overrides set the OPD recipe, so "
                f"{clash} must stay at their defaults; drop them or drop the recipe"
            )

    def recipe_name(self) -> str | None:
        """The named recipe under ``opd_overrides`` (``None`` without a recipe).

        Examples:
            >>> CompareConfig(opd_recipe="paper").recipe_name()
            'paper'
            >>> CompareConfig(opd_overrides={"lr": 1e-4}).recipe_name()
            'default'
            >>> CompareConfig().recipe_name() is None
            True
        """
        if self.opd_recipe is None and self.opd_overrides is None:
            return None
        return self.opd_recipe or "default"

    def recipe(self) -> dict | None:
        """The ``OPDConfig`` fields of ``opd_recipe`` and ``opd_overrides`` (``None`` without).

        Examples:
            >>> CompareConfig(task="PushCube-v1", opd_recipe="default").recipe()["rounds"]
            6
            >>> CompareConfig(opd_overrides={"act_noise_scale": 0.4}).recipe()["act_noise_scale"]
            0.4
        """
        from torchrl_wamopd.trainers.config import OPD_RECIPES

        name = self.recipe_name()
        if name is None:
            return None
        return {**OPD_RECIPES[name], **(self.opd_overrides or {})}

    def resolved(self, card: dict) -> CompareConfig:
        """A copy with ``max_macro_steps`` / ``opd_trajectories`` filled in from a release card.

        Examples:
            >>> c = CompareConfig().resolved({"release_config": {"max_macro_steps": 32}})
            >>> c.max_macro_steps, c.opd_trajectories
            (32, 5)
        """
        from torchrl_wamopd.releases import release_horizon
        from torchrl_wamopd.trainers import OPDConfig
        from torchrl_wamopd.workflows import opd_trajectories

        horizon = int(self.max_macro_steps or release_horizon(card))
        recipe = self.recipe()
        if recipe is None:
            contexts = self.opd_contexts
            traj = self.opd_trajectories or max(1, contexts // horizon)
        elif self.opd_trajectories is None:  # whole episodes, as ``wamopd opd`` collects
            whole = opd_trajectories(horizon, contexts=recipe.get("contexts", OPDConfig.contexts))
            traj, contexts = whole["num_trajectories"], whole["contexts"]
        else:
            traj, contexts = self.opd_trajectories, recipe.get("contexts", OPDConfig.contexts)
        out = replace(self, max_macro_steps=horizon, opd_trajectories=int(traj))
        out.opd_contexts = int(contexts)  # derived from the recipe: not a given field to check
        return out

    @property
    def eval_seeds(self) -> list[int]:
        """The held-out scene seeds."""
        from torchrl_wamopd.workflows import EVAL_SEED_BASE

        base = EVAL_SEED_BASE + self.first_seed
        return list(range(base, base + self.num_seeds))

    def round_env_steps(self, chunk: int) -> int:
        """Env steps of one OPD package / round: ``opd_contexts x chunk``."""
        return self.opd_contexts * int(chunk)

    def wam_rounds(self, chunk: int) -> list[int]:
        """The budgets of ``opd_iterative`` / ``ppo_student`` in whole OPD rounds."""
        r = self.round_env_steps(chunk)
        return sorted({max(1, math.ceil(b / r)) for b in self.wam_budgets})

    def scratch_budgets(self) -> list[int]:
        """The budgets of ``ppo_scratch`` (whole PPO batches)."""
        step = self.ppo_frames_per_batch
        if self.ppo_budgets:
            return sorted({math.ceil(b / step) * step for b in self.ppo_budgets})
        return log_budgets(self.ppo_frames, self.ppo_points, step=step)

    def opd_config(self, mode: str, rounds: int = 1, *, context_source: str | None = None):
        """The :class:`~torchrl_wamopd.trainers.OPDConfig` of an OPD method.

        Args:
            mode: ``"fixed_package"`` or ``"iterative"``.
            rounds: iterative rounds.

        Keyword Args:
            context_source: ``"student"`` (OPD), ``"teacher"`` or ``"demos"``
                (off-policy distillation, :data:`OFF_POLICY_METHODS`); ``None``: the
                recipe's (OPD's ``"student"`` unless ``opd_overrides`` names another).

        Examples:
            >>> c = CompareConfig(opd_trajectories=2).opd_config("iterative", 3,
            ...                                                  context_source="teacher")
            >>> c.rounds, c.context_source
            (3, 'teacher')
        """
        cfg = self._opd_config(mode, rounds)
        return cfg if context_source is None else replace(cfg, context_source=context_source)

    def _opd_config(self, mode: str, rounds: int):
        from torchrl_wamopd.trainers import OPDConfig

        common = dict(
            task=self.task,
            num_trajectories=self.opd_trajectories,
            contexts=self.opd_contexts,
            batch_size=self.opd_batch_size,
            lr=self.opd_lr,
            calibration_trajectories=self.opd_calibration_trajectories,
            seed=self.seed,
        )
        if not self.opd_screen:
            common["screening_seeds"] = ()
        else:
            common["screening_seeds"] = screening_seeds(self.opd_screening_scenes)
        recipe = self.recipe()
        if recipe is not None:
            from torchrl_wamopd.workflows import _mode_overrides

            # fixed_package: one package, no rounds to mix or aggregate over
            fields = _mode_overrides(recipe, mode)
            for k in ("rounds", "num_trajectories", "contexts"):  # the comparison's
                fields.pop(k, None)
            rounds = 1 if mode == "fixed_package" else int(rounds)
            return OPDConfig(mode=mode, rounds=rounds, **{**common, **fields})
        if mode == "fixed_package":
            return OPDConfig(mode="fixed_package", epochs=self.opd_epochs, **common)
        return OPDConfig(
            mode="iterative",
            rounds=int(rounds),
            epochs=self.iterative_epochs,
            beta_schedule=self.iterative_beta_schedule,
            beta0=self.iterative_beta0,
            beta_decay=self.iterative_beta_decay,
            **common,
        )

    def student_ppo_config(self, macro_frames: int):
        """The :class:`~torchrl_wamopd.baselines.StudentPPOConfig` of ``ppo_student``."""
        from torchrl_wamopd.baselines import StudentPPOConfig

        return StudentPPOConfig(
            task=self.task,
            reward=self.ppo_student_reward,
            max_macro_steps=self.max_macro_steps,
            total_frames=int(macro_frames),
            frames_per_batch=self.opd_contexts,  # one PPO batch = one OPD round of data
            num_minibatches=max(1, self.opd_contexts // 40),
            lr=self.ppo_student_lr,
            seed=self.seed,
            eval_every=0,
            eval_at_start=False,
            eval_episodes=0,
            checkpoint_every=1,
            num_threads=self.num_threads,
        )

    def scratch_ppo_config(self, frames: int):
        """The :class:`~torchrl_wamopd.baselines.PPOConfig` of ``ppo_scratch``."""
        from torchrl_wamopd.baselines import PPOConfig

        return PPOConfig(
            task=self.task,
            total_frames=int(frames),
            frames_per_batch=self.ppo_frames_per_batch,
            num_minibatches=min(self.ppo_num_minibatches, self.ppo_frames_per_batch),
            num_workers=1,
            seed=self.seed,
            eval_every=0,
            eval_episodes=0,
            checkpoint_every=10**9,
            num_threads=self.num_threads,
        )
