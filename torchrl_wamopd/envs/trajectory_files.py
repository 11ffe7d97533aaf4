"""ManiSkill's trajectory files (``<name>.h5`` + ``<name>.json``), read and checked.

ManiSkill's :class:`mani_skill.utils.wrappers.RecordEpisode` writes a pair of files, and
:mod:`mani_skill.trajectory.replay_trajectory` replays and converts them:

* ``<name>.json``: ``env_info`` (``env_id``, ``env_kwargs``, ``max_episode_steps``),
  optional ``source_type`` / ``source_desc``, and ``episodes``: one entry per episode
  with ``episode_id``, ``episode_seed``, ``reset_kwargs`` (``seed``, ``options``),
  ``control_mode``, ``elapsed_steps`` and the last step's ``success`` / ``fail``;
* ``<name>.h5``: a group ``traj_<episode_id>`` per episode with ``actions`` ``[T, A]``,
  ``terminated`` / ``truncated`` ``[T]`` and optionally ``success`` / ``fail`` /
  ``rewards`` ``[T]``, ``env_states`` (nested groups of ``[T + 1, D]`` arrays, the
  layout of ``env.get_state_dict()``) and ``obs``.

:func:`read_trajectory_file` checks such a pair without a simulator (the structure of
both files, the task, every episode's control mode and seed) and returns a
:class:`TrajectoryFile` that reads one episode's arrays at a time. Whatever makes a
pair unusable raises :class:`TrajectoryFileError`, whose message starts with the file.
The replay into the project's demonstrations is in
:mod:`~torchrl_wamopd.envs.trajectory_demos`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "CONTROL_MODE",
    "TrajectoryEpisode",
    "TrajectoryFile",
    "TrajectoryFileError",
    "file_sha256",
    "json_path_of",
    "read_trajectory_file",
]

CONTROL_MODE = "pd_joint_pos"
"""The control mode of the project's demonstrations, hence of the files it replays."""


class TrajectoryFileError(ValueError):
    """A ManiSkill trajectory file that cannot be used (the message names the file).

    Attributes:
        path: the ``.h5`` file (or the path given for it).
        problem: what is wrong, in words.
    """

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"ManiSkill trajectory file {path}: {problem}")


@dataclass(frozen=True)
class TrajectoryEpisode:
    """One episode's entry of the ``.json`` file.

    Attributes:
        episode_id: its id (the ``.h5`` group is ``traj_<episode_id>``).
        seed: the reset seed (``reset_kwargs["seed"]``, else ``episode_seed``), or ``None``.
        control_mode: the ManiSkill control mode its actions are in.
        elapsed_steps: its number of actions ``T``.
        success: the file's success at its last step (``None``: the task has none).
        reset_options: ``reset_kwargs["options"]`` (``None``: none).
    """

    episode_id: int
    seed: int | None
    control_mode: str
    elapsed_steps: int
    success: bool | None
    reset_options: dict | None = None


@dataclass(frozen=True)
class TrajectoryFile:
    """A checked ManiSkill trajectory pair (see :func:`read_trajectory_file`).

    Attributes:
        path: the ``.h5`` file.
        json_path: its ``.json`` file.
        env_id: the task the episodes were recorded in.
        env_kwargs: the ``gym.make`` keywords they were recorded with.
        max_episode_steps: the recording env's step limit (``None``: not recorded).
        episodes: the episodes, in the ``.json`` file's order.
        action_dim: the width ``A`` of the actions.
        source_type, source_desc: the file's own description of its source.
    """

    path: Path
    json_path: Path
    env_id: str
    env_kwargs: dict
    max_episode_steps: int | None
    episodes: tuple[TrajectoryEpisode, ...]
    action_dim: int
    source_type: str | None = None
    source_desc: str | None = None

    def _group(self, f, episode: TrajectoryEpisode):
        return f[f"traj_{episode.episode_id}"]

    def _read(self, episode: TrajectoryEpisode, read):
        import h5py

        try:
            with h5py.File(self.path, "r") as f:
                return read(self._group(f, episode))
        except (OSError, KeyError, ValueError) as err:
            raise TrajectoryFileError(
                self.path, f"episode {episode.episode_id} cannot be read ({err})"
            ) from err

    def actions(self, episode: TrajectoryEpisode) -> np.ndarray:
        """The episode's actions, float32 ``[T, A]``."""
        return self._read(episode, lambda g: np.asarray(g["actions"][:], dtype=np.float32))

    def success(self, episode: TrajectoryEpisode) -> np.ndarray | None:
        """The episode's per-step success, bool ``[T]`` (``None``: not recorded)."""
        return self._read(
            episode, lambda g: np.asarray(g["success"][:], dtype=bool) if "success" in g else None
        )

    def env_states(self, episode: TrajectoryEpisode) -> dict | None:
        """The episode's env states: nested dicts of ``[T + 1, D]`` arrays (``None``: none)."""

        def read(g):
            if "env_states" not in g:
                return None
            return _to_dict(g["env_states"])

        return self._read(episode, read)


def _to_dict(group) -> dict:
    import h5py

    return {
        k: _to_dict(v) if isinstance(v, h5py.Group) else np.asarray(v[:]) for k, v in group.items()
    }


def json_path_of(path: str | Path) -> Path:
    """The ``.json`` file beside a trajectory ``.h5`` (ManiSkill's own naming rule).

    Examples:
        >>> str(json_path_of("demos/PushCube.rgb.pd_joint_pos.physx_cpu.h5"))
        'demos/PushCube.rgb.pd_joint_pos.physx_cpu.json'
    """
    path = Path(path)
    return path.with_name(path.name[: -len(".h5")] + ".json")


def file_sha256(path: str | Path) -> str:
    """The sha256 hex digest of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _int(value, what: str, path: Path) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TrajectoryFileError(path, f"{what} is {value!r}, not an int")
    return int(value)


def _episode(entry, index: int, path: Path, json_path: Path) -> TrajectoryEpisode:
    if not isinstance(entry, dict):
        raise TrajectoryFileError(path, f"episodes[{index}] of {json_path.name} is not an object")
    for key in ("episode_id", "control_mode", "elapsed_steps"):
        if key not in entry:
            raise TrajectoryFileError(path, f"episodes[{index}] of {json_path.name} has no {key!r}")
    eid = _int(entry["episode_id"], f"episodes[{index}].episode_id", path)
    mode = entry["control_mode"]
    if not isinstance(mode, str):
        raise TrajectoryFileError(path, f"episode {eid}: control_mode {mode!r} is not a string")
    steps = _int(entry["elapsed_steps"], f"episode {eid}: elapsed_steps", path)
    reset = entry.get("reset_kwargs") or {}
    if not isinstance(reset, dict):
        raise TrajectoryFileError(path, f"episode {eid}: reset_kwargs {reset!r} is not an object")
    seed = reset.get("seed", entry.get("episode_seed"))
    if isinstance(seed, list):  # (ManiSkill accepts a one-element list)
        if len(seed) != 1:
            raise TrajectoryFileError(path, f"episode {eid}: {len(seed)} reset seeds {seed}")
        seed = seed[0]
    if seed is not None:
        seed = _int(seed, f"episode {eid}: reset seed", path)
        episode_seed = entry.get("episode_seed")
        if episode_seed is not None and "seed" in reset and int(episode_seed) != seed:
            raise TrajectoryFileError(
                path, f"episode {eid}: reset seed {seed} differs from episode_seed {episode_seed}"
            )
    success = entry.get("success")
    return TrajectoryEpisode(
        episode_id=eid,
        seed=seed,
        control_mode=mode,
        elapsed_steps=steps,
        success=None if success is None else bool(success),
        reset_options=reset.get("options") or None,
    )


def _load_json(path: Path, json_path: Path) -> dict:
    if not json_path.is_file():
        raise TrajectoryFileError(
            path, f"no {json_path.name} beside it (RecordEpisode writes the .h5 and .json pair)"
        )
    try:
        data = json.loads(json_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise TrajectoryFileError(path, f"unreadable {json_path.name} ({err})") from err
    if not isinstance(data, dict) or not isinstance(data.get("env_info"), dict):
        raise TrajectoryFileError(path, f"{json_path.name} has no 'env_info' object")
    if not isinstance(data["env_info"].get("env_id"), str):
        raise TrajectoryFileError(path, f"{json_path.name} has no env_info.env_id")
    if not isinstance(data.get("episodes"), list):
        raise TrajectoryFileError(path, f"{json_path.name} has no 'episodes' list")
    return data


def _check_h5(path: Path, episodes: tuple[TrajectoryEpisode, ...]) -> int:
    """Every episode's group and arrays are there and agree; returns the action width."""
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise TrajectoryFileError(
            path, f"not a readable HDF5 file (torn or truncated?): {err}"
        ) from err
    dims = set()
    try:
        with f:
            for ep in episodes:
                name = f"traj_{ep.episode_id}"
                if name not in f:
                    raise TrajectoryFileError(
                        path, f"episode {ep.episode_id} has no group {name!r}"
                    )
                g = f[name]
                if "actions" not in g or not isinstance(g["actions"], h5py.Dataset):
                    raise TrajectoryFileError(
                        path, f"episode {ep.episode_id}: no 'actions' array (dict actions are not "
                              "supported)"
                    )  # fmt: skip
                shape = g["actions"].shape
                if len(shape) != 2 or shape[0] != ep.elapsed_steps:
                    raise TrajectoryFileError(
                        path, f"episode {ep.episode_id}: actions {shape}, its elapsed_steps is "
                              f"{ep.elapsed_steps}"
                    )  # fmt: skip
                g["actions"][:]  # reads the data: a torn file fails here, not mid-replay
                if "success" in g and g["success"].shape != (ep.elapsed_steps,):
                    raise TrajectoryFileError(
                        path, f"episode {ep.episode_id}: success {g['success'].shape}, "
                              f"{ep.elapsed_steps} actions"
                    )  # fmt: skip
                dims.add(shape[1])
    except (OSError, RuntimeError, KeyError) as err:
        raise TrajectoryFileError(path, f"a torn HDF5 file ({type(err).__name__}: {err})") from err
    if len(dims) > 1:
        raise TrajectoryFileError(path, f"episodes have actions of widths {sorted(dims)}")
    return dims.pop()


def read_trajectory_file(
    path: str | Path,
    *,
    task: str | None = None,
    control_mode: str | None = None,
    seed_range: range | None = None,
    min_episodes: int = 1,
) -> TrajectoryFile:
    """Check a ManiSkill trajectory pair (no simulator) and describe it.

    Args:
        path: the ``.h5`` file; its ``.json`` lies beside it (:func:`json_path_of`).

    Keyword Args:
        task: the task it must have been recorded in (``None``: any).
        control_mode: the control mode every episode must be in (``None``: any).
        seed_range: the range every episode's reset seed must lie in (``None``: any),
            e.g. :data:`~torchrl_wamopd.utils.checks.DEMO_SEEDS`, so that demonstrations
            never share a scene with screening or held-out evaluation.
        min_episodes: the episodes the file must list at least (e.g. the demos wanted).

    Returns:
        A :class:`TrajectoryFile`.

    Raises:
        TrajectoryFileError: no such ``.h5`` or no ``.json`` beside it, either file
            unreadable or torn, no episode, another task, an episode in another control
            mode or with a seed outside ``seed_range``, fewer than ``min_episodes``
            episodes, or the two files disagree. The message names the file (and the
            episode).

    Examples:
        >>> import tempfile, h5py
        >>> path = tempfile.mkdtemp() + "/demo.h5"
        >>> h5py.File(path, "w").close()
        >>> read_trajectory_file(path)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_wamopd.envs.trajectory_files.TrajectoryFileError: ManiSkill trajectory file .../demo.h5: no demo.json beside it (RecordEpisode writes the .h5 and .json pair)
    """
    path = Path(path)
    if path.suffix != ".h5":
        raise TrajectoryFileError(path, "not a .h5 file (ManiSkill trajectories are .h5 + .json)")
    if not path.is_file():
        raise TrajectoryFileError(path, "no such file")
    json_path = json_path_of(path)
    data = _load_json(path, json_path)
    info = data["env_info"]
    env_id = info["env_id"]
    if task is not None and env_id != task:
        raise TrajectoryFileError(path, f"recorded in {env_id!r}, the config's task is {task!r}")
    episodes = tuple(_episode(e, i, path, json_path) for i, e in enumerate(data["episodes"]))
    if not episodes:
        raise TrajectoryFileError(path, f"{json_path.name} lists no episodes")
    ids = [e.episode_id for e in episodes]
    if len(set(ids)) != len(ids):
        raise TrajectoryFileError(path, f"{json_path.name} lists an episode id twice")
    for ep in episodes:
        if control_mode is not None and ep.control_mode != control_mode:
            raise TrajectoryFileError(
                path,
                f"episode {ep.episode_id} was recorded in control mode {ep.control_mode!r}, the "
                f"project's env needs {control_mode!r} (ManiSkill's replay_trajectory "
                f"--target-control-mode {control_mode} --save-traj converts a pd_joint_delta_pos "
                "file; the end-effector modes cannot be converted back)",
            )
        if seed_range is not None and ep.seed is not None and ep.seed not in seed_range:
            raise TrajectoryFileError(
                path,
                f"episode {ep.episode_id} has reset seed {ep.seed}, outside "
                f"[{seed_range.start}, {seed_range.stop}): demonstrations must not share a scene "
                "with screening or held-out evaluation",
            )
    if len(episodes) < min_episodes:
        raise TrajectoryFileError(
            path, f"{json_path.name} lists {len(episodes)} episodes, {min_episodes} are wanted"
        )
    action_dim = _check_h5(path, episodes)
    kwargs = info.get("env_kwargs") or {}
    steps = info.get("max_episode_steps")
    return TrajectoryFile(
        path=path,
        json_path=json_path,
        env_id=env_id,
        env_kwargs=dict(kwargs) if isinstance(kwargs, dict) else {},
        max_episode_steps=steps if isinstance(steps, int) else None,
        episodes=episodes,
        action_dim=action_dim,
        source_type=data.get("source_type"),
        source_desc=data.get("source_desc"),
    )
