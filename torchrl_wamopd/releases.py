"""Released WAM pairs: :class:`Release` (student, teacher, codec, card) and its env factory.

A release is a folder written by ``wamopd release``
(:func:`torchrl_wamopd.trainers.release.release`): ``codec/``, ``teacher/``,
``student/`` and ``card.json``. The package ships some under
``torchrl_wamopd/released/<task>``; :meth:`Release.load` takes either such a task or
a folder, checks the card against the stored configs and returns the frozen models
with everything that is needed to run them (:meth:`Release.env_fn`).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from torchrl_wamopd.models import FrameAutoencoder
from torchrl_wamopd.modules import WorldActionModel
from torchrl_wamopd.trainers.config_tree import flat_view
from torchrl_wamopd.transforms.wam_env import WAMEnv, make_wam_env
from torchrl_wamopd.utils.checks import check_float
from torchrl_wamopd.utils.io import read_json

__all__ = [
    "RELEASED_ROOT",
    "Release",
    "load_released",
    "release_card",
    "release_horizon",
    "released_dir",
]

#: Where released checkpoints live inside the package (``torchrl_wamopd/released/<task>``).
RELEASED_ROOT = Path(__file__).resolve().parent / "released"

#: Episode length (macro-steps) of a card without a ``release_config.max_macro_steps``.
DEFAULT_HORIZON = 20


def released_dir(task: str, root: str | Path | None = None) -> Path:
    """Folder of a task's release (``torchrl_wamopd/released/<task>`` by default).

    Examples:
        >>> released_dir("PushCube-v1") == RELEASED_ROOT / "PushCube-v1"
        True
    """
    return Path(root) if root is not None else RELEASED_ROOT / task


def release_horizon(card: dict) -> int:
    """Episode length in macro-steps that a release was screened with (its card's config).

    Evaluation and OPD collection default to it, so a task whose demonstrations need
    more than 20 macro-steps (LiftPegUpright-v1) is run at the horizon it was
    released at.

    Examples:
        >>> release_horizon({"release_config": {"max_macro_steps": 32}})
        32
        >>> release_horizon({})
        20
    """
    rc = flat_view(card.get("release_config", {}))
    return int(rc.get("max_macro_steps", DEFAULT_HORIZON))


def release_card(task_or_dir: str | Path | None, *, path: str | Path | None = None) -> dict:
    """The model card of a release, without loading its models.

    ``task_or_dir`` and ``path`` are read as by :meth:`Release.load`.

    Raises:
        FileNotFoundError: no ``card.json`` in the folder (names it and the packaged tasks).

    Examples:
        >>> release_horizon(release_card("PushCube-v1"))
        20
    """
    folder = _release_folder(task_or_dir, path)
    card_path = folder / "card.json"
    if not card_path.is_file():
        available = sorted(p.name for p in RELEASED_ROOT.glob("*") if (p / "card.json").exists())
        raise FileNotFoundError(
            f"no released checkpoint at {folder} (missing card.json); released tasks: {available}"
        )
    return read_json(card_path)


def _with_defaults(config_cls, values: dict) -> dict:
    """``values`` completed with ``config_cls``'s defaults for the fields it lacks.

    JSON lists (a multi-task model's ``tasks``) become tuples, as the configs hold them.
    """
    defaults = {
        f.name: f.default
        for f in dataclasses.fields(config_cls)
        if f.default is not dataclasses.MISSING
    }
    return {k: tuple(v) if isinstance(v, list) else v for k, v in {**defaults, **values}.items()}


def _release_folder(task_or_dir: str | Path | None, path: str | Path | None) -> Path:
    """The folder that ``Release.load(task_or_dir, path=path)`` reads."""
    if path is not None:
        return Path(path)
    if task_or_dir is None:
        raise ValueError("give a task or a path")
    if isinstance(task_or_dir, Path):
        return task_or_dir
    name = str(task_or_dir)
    looks_like_path = os.sep in name or (os.altsep is not None and os.altsep in name)
    packaged = released_dir(name)
    if looks_like_path or (not (packaged / "card.json").is_file() and Path(name).is_dir()):
        return Path(name)
    return packaged


def _freeze(*models) -> None:
    for m in models:
        m.eval()
        for p in m.parameters():
            p.requires_grad_(False)


@dataclass(eq=False)
class Release:
    """A released (student, teacher) WAM pair with its frame codec and model card.

    Build one with :meth:`load`; construct it directly for models that have no card
    (then give ``task``).

    Attributes:
        student: the released one-step student (frozen, ``eval()``).
        teacher: the many-step teacher (frozen, ``eval()``).
        codec: the frozen frame codec both models read.
        card: the model card (``card.json``; ``{}`` for a pair without one).
        task: the ManiSkill task (the card's ``"task"`` when not given).
        path: the release folder (``None`` when not loaded from disk).

    Examples:
        >>> release = Release.load("PushCube-v1")
        >>> release.task, release.horizon, release.student.sampler, release.teacher.sampler
        ('PushCube-v1', 20, 'consistency', 'euler')
        >>> env = release.env_fn(max_macro_steps=2)()  # the WAM env the pair runs in
        >>> env.reset(seed=0)["history", "latents"].shape[-3:] == release.codec.config.latent_shape
        True
        >>> env.close()
    """

    student: WorldActionModel = field(repr=False)
    teacher: WorldActionModel = field(repr=False)
    codec: FrameAutoencoder = field(repr=False)
    card: dict = field(default_factory=dict, repr=False)
    task: str | None = None
    path: Path | None = None

    def __post_init__(self):
        card_task = self.card.get("task")
        if self.task is None:
            if card_task is None:
                raise ValueError("Release needs a task: pass task= or a card with a 'task' entry")
            self.task = card_task
        elif self.card.get("tasks") and self.task not in self.card["tasks"]:
            raise ValueError(
                f"Release(task={self.task!r}) but its card is for the tasks {self.card['tasks']}"
            )
        elif not self.card.get("tasks") and card_task is not None and card_task != self.task:
            raise ValueError(f"Release(task={self.task!r}) but its card is for {card_task!r}")
        if self.path is not None:
            self.path = Path(self.path)

    @classmethod
    def load(
        cls, task_or_dir: str | Path | None = None, *, path: str | Path | None = None
    ) -> Release:
        """Load a release and check its card against the stored configs.

        Args:
            task_or_dir: a task with a release inside the package
                (``torchrl_wamopd/released/<task>``), or a release folder (a
                :class:`~pathlib.Path`, a string with a path separator, or the name of
                an existing folder that is not a packaged task).

        Keyword Args:
            path: a release folder (e.g. one written by ``wamopd release``); it wins
                over ``task_or_dir``.

        Returns:
            The release, with every model frozen and in ``eval()`` mode.

        Raises:
            FileNotFoundError: no ``card.json`` in the folder (names it and the packaged
                tasks).
            ValueError: the card does not match the stored configs (the model kind of
                ``teacher/`` and ``student/`` included), or holds no task.

        Examples:
            >>> Release.load("PushCube-v1").card["screening"]["units"]
            10
            >>> Release.load("NoSuchTask-v1")  # doctest: +ELLIPSIS
            Traceback (most recent call last):
            ...
            FileNotFoundError: no released checkpoint at ... (missing card.json); released tasks: [...]
        """
        folder = _release_folder(task_or_dir, path)
        card_path = folder / "card.json"
        card = release_card(task_or_dir, path=path)
        if "task" not in card:
            raise ValueError(f"{card_path}: the card has no 'task' entry")
        codec = FrameAutoencoder.from_pretrained(folder / "codec")
        teacher = WorldActionModel.from_pretrained(folder / "teacher")
        student = WorldActionModel.from_pretrained(folder / "student")
        # (a card written before a config field existed holds no entry for it: its default)
        model_config = _with_defaults(type(teacher.config), card["model_config"])
        if asdict(teacher.config) != model_config or asdict(student.config) != model_config:
            raise ValueError(
                f"{card_path}: model_config does not match the stored teacher/student configs"
            )
        if asdict(codec.config) != _with_defaults(type(codec.config), card["codec_config"]):
            raise ValueError(f"{card_path}: codec_config does not match {folder / 'codec'}")
        for role, model in (("teacher", teacher), ("student", student)):
            recorded = card.get(f"{role}_sampler")  # (cards of every release rule hold it)
            kind = recorded.get("sampler") if isinstance(recorded, dict) else None
            if kind is not None and kind != model.sampler:
                raise ValueError(
                    f"{card_path}: {role}_sampler records a {kind!r} sampler, but "
                    f"{folder / role} holds a {model.sampler!r} model (teacher and student "
                    "swapped, or a folder from another release?)"
                )
        _freeze(teacher, student, codec)
        return cls(student=student, teacher=teacher, codec=codec, card=card, path=folder)

    def noise_scale(self, role: str) -> float:
        """The deployment temperature the card records for ``role`` (1.0 when it has none).

        A one-step sampler's best noise scale is rarely 1, so every card of the current
        release rule records, for the teacher and for the student separately, the
        scale chosen on screening units (``card["deployment"]``). Evaluation, OPD
        collection and comparisons use it unless their caller names another.

        Args:
            role: ``"teacher"`` or ``"student"``.

        Raises:
            ValueError: ``role`` is neither.

        Examples:
            >>> Release.load("PushCube-v1").noise_scale("student") >= 0
            True
        """
        if role not in ("teacher", "student"):
            raise ValueError(f"noise_scale(role={role!r}): role must be 'teacher' or 'student'")
        value = self.card.get("deployment", {}).get(f"{role}_noise_scale", 1.0)
        where = f"card.json of {self.path}" if self.path is not None else "the card"
        return check_float(value, f"{where}: deployment.{role}_noise_scale", low=0.0)

    def policy(self, role: str = "student", *, noise_scale: float | None = None, **kwargs):
        """A :class:`~torchrl_wamopd.modules.WAMPolicy` of ``role`` at its card temperature.

        Args:
            role: ``"student"`` (default) or ``"teacher"``.

        Keyword Args:
            noise_scale: another temperature (``None``: :meth:`noise_scale` of ``role``).
            **kwargs: further ``WAMPolicy`` arguments (``fresh_noise``, ``noise_bank``, ...).

        Examples:
            >>> release = Release.load("PushCube-v1")
            >>> release.policy("teacher", noise_scale=0.5).noise_scale
            0.5
        """
        from torchrl_wamopd.modules import WAMPolicy

        model = self.student if role == "student" else self.teacher
        scale = self.noise_scale(role) if noise_scale is None else float(noise_scale)
        return WAMPolicy(model, noise_scale=scale, **kwargs)

    @property
    def tasks(self) -> list[str]:
        """Every task the pair was released on: ``[task]``, or a multi-task pair's tasks.

        Examples:
            >>> Release.load("PushCube-v1").tasks
            ['PushCube-v1']
        """
        return list(self.card.get("tasks") or [self.task])

    @property
    def name(self) -> str:
        """The release's name: its task, or a multi-task pair's tasks joined by ``+``.

        A packaged release lives in ``torchrl_wamopd/released/<name>``, so
        ``Release.load(release.name)`` loads it again.

        Examples:
            >>> Release.load("PushCube-v1").name
            'PushCube-v1'
        """
        return "+".join(self.tasks)

    @property
    def horizon(self) -> int:
        """Episode length in macro-steps the release was screened with (:func:`release_horizon`)."""
        return release_horizon(self.card)

    def env_fn(self, *, task: str | None = None, **overrides) -> Callable[[], WAMEnv]:
        """A zero-argument factory of the WAM env the release's models run in.

        The factory calls :func:`~torchrl_wamopd.transforms.make_wam_env` with the
        release's task, codec, the student's config and ``max_macro_steps=horizon``;
        it is a :func:`functools.partial`, so it pickles and can be shipped to
        collector or evaluation workers.

        Keyword Args:
            task: another task to build the env of (default: :attr:`task`); a multi-task
                pair's env of any of its :attr:`tasks` gets that task's one-hot.
            **overrides: keyword arguments of ``make_wam_env`` that replace or extend
                the defaults (``max_macro_steps``, ``seed``, ``config``,
                ``reward_mode``, ...).

        Examples:
            >>> release = Release.load("PushCube-v1")
            >>> make = release.env_fn(max_macro_steps=3, seed=7)
            >>> make.keywords["max_macro_steps"], make.keywords["seed"], make.args
            (3, 7, ('PushCube-v1',))
        """
        kwargs = {
            "codec": self.codec,
            "config": self.student.config,
            "max_macro_steps": self.horizon,
            **overrides,
        }
        return functools.partial(make_wam_env, self.task if task is None else task, **kwargs)


def load_released(
    task: str | None = None, *, path: str | Path | None = None
) -> tuple[WorldActionModel, WorldActionModel, FrameAutoencoder, dict]:
    """Load a released ``(student, teacher, codec, card)``; kept for compatibility.

    New code uses :meth:`Release.load`, which returns the same models as one object
    with the release's horizon and env factory. This reads the packaged release of
    ``task`` (``path=None``) or the folder ``path``, exactly as before.

    Args:
        task: a task with a release inside the package (``torchrl_wamopd/released``).

    Keyword Args:
        path: a release folder instead (e.g. one written by ``wamopd release``).

    Raises:
        FileNotFoundError: no release for ``task`` / at ``path`` (names the folder).
        ValueError: the card does not match the stored configs.

    Examples:
        >>> student, teacher, codec, card = load_released("PushCube-v1")
        >>> card["task"], student.sampler
        ('PushCube-v1', 'consistency')
    """
    if path is None:
        if task is None:
            raise ValueError("give a task or a path")
        path = released_dir(task)
    r = Release.load(path=path)
    return r.student, r.teacher, r.codec, r.card
