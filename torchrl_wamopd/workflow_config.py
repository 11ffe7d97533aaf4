"""The configs of ``wamopd eval`` and ``wamopd quickstart`` as data (no torch imported).

:class:`EvalConfig` says which models ``wamopd eval`` evaluates on which units;
:class:`QuickstartConfig` which OPD runs ``wamopd quickstart`` makes (its ``opd``
section: :class:`~torchrl_wamopd.trainers.OPDConfig` fields over the named recipe)
and on which held-out units it evaluates them. Both round-trip through JSON
(:class:`~torchrl_wamopd.trainers.config.JsonConfig`) and record
:data:`SCHEMA_VERSION`; a file without one, or without some fields, loads with the
defaults. Run control (``--out``, ``--workers``, ``--video``, ``--cache``) is not config.

Examples:
    >>> cfg = QuickstartConfig(opd={"epochs": 1}, mode="both")
    >>> cfg.modes, cfg.opd_overrides()["epochs"], cfg.opd_overrides()["contexts"]
    (['fixed_package', 'iterative'], 1, 960)
    >>> EvalConfig(num_seeds=2, split="screening", first_seed=5).seeds
    [900005, 900006]
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Literal

from torchrl_wamopd.trainers.config import OPD_RECIPES, JsonConfig, OPDConfig, recipe_trajectories
from torchrl_wamopd.utils.checks import (
    HELD_OUT_SEEDS,
    SCREENING_SEEDS,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_seeds,
)

__all__ = [
    "ITERATIVE_ARM",
    "ITERATIVE_FIELDS",
    "SCHEMA_VERSION",
    "EvalConfig",
    "QuickstartConfig",
    "eval_split",
    "mode_overrides",
]

#: The version of the config files :class:`EvalConfig` and :class:`QuickstartConfig`
#: write (``schema_version``); a file without one is read as version 1.
SCHEMA_VERSION = 1
#: The scene-seed splits ``EvalConfig.split`` names.
SPLITS = {"heldout": HELD_OUT_SEEDS, "screening": SCREENING_SEEDS}
#: Names of the reference models an evaluation always has.
REFERENCES = ("teacher", "released")
#: The fields only an iterative OPD run has, with the values an iterative run of the
#: quickstart takes when its recipe sets no ``rounds`` (``--mode iterative`` or ``both``
#: over a fixed-package recipe, such as the default): six rounds over the aggregated
#: buffer, the teacher acting with probability 0.5, 0.25, ... (DAgger mixing).
ITERATIVE_ARM = {"rounds": 6, "aggregate": True, "beta_schedule": "exponential", "beta0": 0.5,
                 "beta_decay": 0.5}  # fmt: skip
#: OPDConfig fields that only an iterative run has.
ITERATIVE_FIELDS = tuple(ITERATIVE_ARM)
_MODES = ("fixed_package", "iterative", "both")


def eval_split(name: str) -> range:
    """The scene seeds of a split: ``"heldout"`` (1000000 on) or ``"screening"`` (900000 on).

    Examples:
        >>> eval_split("screening").start, eval_split("heldout").start
        (900000, 1000000)
    """
    return SPLITS[check_choice(name, "split", tuple(SPLITS))]


def mode_overrides(overrides: Mapping, mode: str) -> dict:
    """A recipe's fields for ``mode``: its own mode dropped, iterative fields only if iterative.

    An iterative run of a recipe that sets no ``rounds`` (a fixed-package recipe) takes
    :data:`ITERATIVE_ARM` under the recipe's fields.

    Examples:
        >>> mode_overrides({"mode": "iterative", "rounds": 6, "lr": 3e-4}, "fixed_package")
        {'lr': 0.0003}
        >>> mode_overrides({"lr": 3e-4}, "iterative")["rounds"]
        6
    """
    drop = ("task", "mode") + (ITERATIVE_FIELDS if mode == "fixed_package" else ())
    fields = {k: v for k, v in overrides.items() if k not in drop}
    if mode == "iterative" and "rounds" not in overrides:
        fields = {**ITERATIVE_ARM, **fields}
    return fields


def _check_version(value, name: str) -> int:
    return check_int(value, name, low=1, high=SCHEMA_VERSION)


def _check_task(value, name: str) -> str:
    if not isinstance(value, str) or not value:
        raise TypeError(f"{name} must be a non-empty task id, got {value!r}")
    return value


def _check_release(value, name: str) -> str | None:
    if value is not None and (not isinstance(value, str) or not value):
        raise TypeError(f"{name} must be a release folder or None, got {value!r}")
    return value


def _check_list(value, name: str) -> tuple:
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise TypeError(f"{name} must be a list, got {value!r}")
    return tuple(value)


def _check_banks(value, name: str) -> tuple[int, ...]:
    banks = tuple(
        check_int(b, f"{name}[{i}]", low=0) for i, b in enumerate(_check_list(value, name))
    )
    if not banks:
        raise ValueError(f"{name} needs at least one noise bank, got {list(banks)}")
    if len(set(banks)) != len(banks):
        raise ValueError(f"{name} has repeated banks: {list(banks)}")
    return banks


def _check_steps(value, name: str) -> int | None:
    return None if value is None else check_int(value, name, low=1)


@dataclass
class EvalConfig(JsonConfig):
    """What ``wamopd eval`` evaluates: the models and the exactly paired units.

    Attributes:
        schema_version: the config file's version (:data:`SCHEMA_VERSION`).
        task: ManiSkill task of the release.
        release: release folder (``None``: the packaged release of ``task``).
        adapters: ``NAME=PATH`` of OPD adapter files (safetensors), each evaluated as a
            student named ``NAME`` beside the teacher and the released student.
        num_seeds: scene seeds of the split to evaluate on (times the banks).
        first_seed: offset into the split's scene seeds.
        split: held-out scenes (``"heldout"``, 1000000 on) or screening scenes
            (``"screening"``, 900000 on, for choices such as noise_scales that must
            not see held-out ones).
        banks: the locked noise banks every scene is run with.
        max_macro_steps: episode length in macro-steps (``None``: the release's horizon).
        noise_scales: also evaluate the released student and every adapters student at
            these deployment temperatures (the noise times S; 0: the deterministic
            solve), named NAME@S; the teacher stays at its own.
        randomize: randomise every scene from its scene seed
            (:class:`~torchrl_wamopd.envs.randomize.RandomizeSpec` text: ``"default"``,
            ``"camera_pos=0.02,light_intensity=0.3,seed=0"``, or both); every policy of a
            unit sees the same randomised scene. ``None``: the task's own scenes (and
            ``to_dict`` leaves the field out, as configs written before it).
        tasks: the tasks to evaluate, each reported on its own (never pooled); ``None``:
            every task of a multi-task release, else ``task`` (``to_dict`` leaves
            ``None`` out).

    Examples:
        >>> cfg = EvalConfig(adapters=("opd=run/selected/adapters.safetensors",), banks=(0,))
        >>> EvalConfig.from_dict(cfg.to_dict()) == cfg, cfg.to_dict()["schema_version"]
        (True, 1)
        >>> cfg.adapter_paths()
        {'opd': 'run/selected/adapters.safetensors'}
        >>> EvalConfig(banks=(0, 0))
        Traceback (most recent call last):
        ...
        ValueError: EvalConfig.banks has repeated banks: [0, 0]
    """

    schema_version: int = SCHEMA_VERSION
    task: str = "PushCube-v1"
    release: str | None = None
    adapters: tuple[str, ...] = ()
    num_seeds: int = 20
    first_seed: int = 0
    split: Literal["heldout", "screening"] = "heldout"
    banks: tuple[int, ...] = (0, 1)
    max_macro_steps: int | None = None
    noise_scales: tuple[float, ...] = ()
    randomize: str | None = None
    tasks: tuple[str, ...] | None = None

    def __post_init__(self):
        n = type(self).__name__
        self.schema_version = _check_version(self.schema_version, f"{n}.schema_version")
        _check_task(self.task, f"{n}.task")
        if self.tasks is not None:
            self.tasks = _check_list(self.tasks, f"{n}.tasks")
            for t in self.tasks:
                _check_task(t, f"{n}.tasks entry")
            if not self.tasks or len(set(self.tasks)) != len(self.tasks):
                raise ValueError(f"{n}.tasks must name distinct tasks, got {list(self.tasks)}")
        _check_release(self.release, f"{n}.release")
        self.adapters = _check_list(self.adapters, f"{n}.adapters")
        names = []
        for spec in self.adapters:
            name, _, path = spec.partition("=") if isinstance(spec, str) else ("", "", "")
            if not name or not path:
                raise ValueError(f"{n}.adapters expects NAME=PATH entries, got {spec!r}")
            if name in REFERENCES:
                raise ValueError(f"{n}.adapters name {name!r} is taken by a reference model")
            names.append(name)
        if len(set(names)) != len(names):
            raise ValueError(f"{n}.adapters has repeated names: {names}")
        self.num_seeds = check_int(self.num_seeds, f"{n}.num_seeds", low=1)
        self.first_seed = check_int(self.first_seed, f"{n}.first_seed", low=0)
        check_choice(self.split, f"{n}.split", tuple(SPLITS))
        check_seeds(self.seeds, f"{n} {self.split} eval seeds", split=SPLITS[self.split])
        self.banks = _check_banks(self.banks, f"{n}.banks")
        self.max_macro_steps = _check_steps(self.max_macro_steps, f"{n}.max_macro_steps")
        self.noise_scales = tuple(
            check_float(s, f"{n}.noise_scales[{i}]", low=0.0)
            for i, s in enumerate(_check_list(self.noise_scales, f"{n}.noise_scales"))
        )
        if len(set(self.noise_scales)) != len(self.noise_scales):
            raise ValueError(f"{n}.noise_scales has repeats: {list(self.noise_scales)}")
        if self.randomize is not None:
            try:
                self.randomize_spec().check_task(self.task)
            except (TypeError, ValueError, KeyError) as err:
                raise type(err)(f"{n}.randomize: {err}") from err

    def to_dict(self) -> dict:
        """JSON-able dict (without ``randomize`` or ``tasks`` when they are ``None``)."""
        data = super().to_dict()
        for name in ("randomize", "tasks"):
            if data.get(name) is None:
                data.pop(name, None)
        return data

    def randomize_spec(self):
        """:attr:`randomize` as a :class:`~torchrl_wamopd.envs.randomize.RandomizeSpec`.

        Examples:
            >>> EvalConfig(randomize="camera_pos=0.02,seed=4").randomize_spec().describe()
            'camera_pos=0.02, seed=4'
            >>> EvalConfig().randomize_spec() is None
            True
        """
        if self.randomize is None:
            return None
        from torchrl_wamopd.envs.randomize import RandomizeSpec

        return RandomizeSpec.from_string(self.randomize, task=self.task)

    @property
    def seeds(self) -> list[int]:
        """The scene seeds: ``num_seeds`` of the split from ``first_seed`` on."""
        first = SPLITS[self.split].start + self.first_seed
        return list(range(first, first + self.num_seeds))

    def adapter_paths(self) -> dict[str, str]:
        """``{NAME: PATH}`` of :attr:`adapters`, in order."""
        return dict(spec.partition("=")[::2] for spec in self.adapters)


@dataclass
class QuickstartConfig(JsonConfig):
    """What ``wamopd quickstart`` runs: OPD of a released pair, then a paired evaluation.

    Attributes:
        schema_version: the config file's version (:data:`SCHEMA_VERSION`).
        task: ManiSkill task of the release.
        release: release folder (``None``: the packaged release of ``task``).
        recipe: the named OPD recipe the opd section goes over (``OPD_RECIPES``):
            'default' (the same for every task) or 'paper'.
        mode: OPD mode: fixed_package, iterative, or both (two OPD runs); ``None``: the
            opd section's mode, else the recipe's.
        opd: OPDConfig fields over the recipe (the section of an OPD recipe file).
            Without num_trajectories, trajectories are whole episodes of
            max_macro_steps (the recipe's count is for 20-step episodes).
        num_seeds: held-out scene seeds (times the banks).
        banks: the locked noise banks every scene is run with.
        max_macro_steps: episode length in macro-steps of the evaluation and of the OPD
            trajectories (``None``: the release's horizon).
        screen: screen every OPD iteration and select a checkpoint (``False``: the last).

    Examples:
        >>> cfg = QuickstartConfig(recipe="paper", opd={"contexts": 80})
        >>> QuickstartConfig.from_dict(cfg.to_dict()) == cfg, cfg.modes
        (True, ['fixed_package'])
        >>> QuickstartConfig(opd={"epochs": 0})
        Traceback (most recent call last):
        ...
        ValueError: QuickstartConfig.opd.epochs must be >= 1, got 0
        >>> QuickstartConfig(opd={"epochz": 3})
        Traceback (most recent call last):
        ...
        KeyError: "QuickstartConfig.opd has unknown OPDConfig fields ['epochz']"
    """

    schema_version: int = SCHEMA_VERSION
    task: str = "PushCube-v1"
    release: str | None = None
    recipe: Literal["default", "paper"] = "default"
    mode: Literal["fixed_package", "iterative", "both"] | None = None
    opd: dict = field(default_factory=dict)
    num_seeds: int = 10
    banks: tuple[int, ...] = (0, 1)
    max_macro_steps: int | None = None
    screen: bool = True

    def __post_init__(self):
        n = type(self).__name__
        self.schema_version = _check_version(self.schema_version, f"{n}.schema_version")
        _check_task(self.task, f"{n}.task")
        _check_release(self.release, f"{n}.release")
        check_choice(self.recipe, f"{n}.recipe", tuple(sorted(OPD_RECIPES)))
        if self.mode is not None:
            check_choice(self.mode, f"{n}.mode", _MODES)
        if not isinstance(self.opd, Mapping):
            raise TypeError(f"{n}.opd must be a JSON object of OPDConfig fields, got {self.opd!r}")
        unknown = sorted(
            set(self.opd) - {f.name for f in fields(OPDConfig)} - set(OPDConfig.flat_keys())
        )
        if unknown:
            raise KeyError(f"{n}.opd has unknown OPDConfig fields {unknown}")
        self.opd = {k: tuple(v) if isinstance(v, list) else v for k, v in self.opd.items()}
        self.num_seeds = check_int(self.num_seeds, f"{n}.num_seeds", low=1)
        self.banks = _check_banks(self.banks, f"{n}.banks")
        self.max_macro_steps = _check_steps(self.max_macro_steps, f"{n}.max_macro_steps")
        check_bool(self.screen, f"{n}.screen")
        if self.opd.get("mode", "fixed_package") not in _MODES[:2]:
            check_choice(self.opd["mode"], f"{n}.opd.mode", _MODES[:2])
        overrides = self.opd_overrides()
        for mode in self.modes:  # each OPD run's config, as far as it is known without a card
            opd = mode_overrides(overrides, mode)
            opd.setdefault("num_trajectories", 1)  # else whole episodes of the horizon
            try:
                OPDConfig(**opd, task=self.task, mode=mode)
            except (TypeError, ValueError) as err:
                raise type(err)(str(err).replace("OPDConfig.", f"{n}.opd.")) from None

    @property
    def modes(self) -> list[str]:
        """The OPD runs' modes: ``mode`` (``"both"``: two), else the recipe's."""
        mode = self.mode or self.opd_overrides().get("mode", "fixed_package")
        return ["fixed_package", "iterative"] if mode == "both" else [mode]

    def opd_overrides(self) -> dict:
        """The ``OPDConfig`` fields of the OPD runs (``workflows.quickstart``'s ``opd_overrides``).

        The recipe's fields, then the opd section; ``screen=False`` empties
        ``screening_seeds``. The recipe's trajectory count stays only while its contexts do
        (:func:`~torchrl_wamopd.trainers.config.recipe_trajectories`); otherwise the
        trajectories become whole episodes of the horizon.
        """
        recipe = OPD_RECIPES[self.recipe]
        out = {**recipe, **self.opd}
        if (
            "num_trajectories" not in self.opd
            and recipe_trajectories(recipe, out.get("contexts", OPDConfig.contexts)) is None
        ):
            out.pop("num_trajectories", None)
        if not self.screen:
            out["screening_seeds"] = ()
        return out
