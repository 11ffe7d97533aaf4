"""ManiSkill trajectory files to the project's demonstrations, and back.

**Reading** (:func:`import_maniskill_demos`). The project's WAM trains on frames it
renders itself, in its own action convention (macro-steps of ``H`` arm targets relative
to the joints at the chunk's start, gripper absolute: see
:mod:`~torchrl_wamopd.envs.demos`), so a file's episodes are *replayed*, never copied:
each episode is reset from its recorded seed in the project's env
(``ManiSkillEnv(task, obs_mode="rgb", action_chunk=H, control_mode="pd_joint_pos",
relative_actions=True)``) and its recorded ``pd_joint_pos`` targets are sent chunk by
chunk, exactly as the motion planner's are. Fidelity is checked on each episode:

* the scene after the reset equals the file's ``env_states[0]`` (every entry of every
  actor and articulation, to :data:`INITIAL_STATE_TOLERANCE`), where the file has states;
* the replay's success (latched, as the project's env reports it) equals the file's
  (``success`` at any recorded step);
* the largest distance between an object's replayed and recorded position at the chunk
  boundaries is reported (``max_position_error_m``): contacts amplify float rounding, so
  a faithful replay drifts by a fraction of a millimetre, not zero.

Only episodes that succeed in the file *and* reproduce are stored; the others are
counted and listed (id and reason) in ``demos.json``'s ``"source"``. The folder is the
one :func:`~torchrl_wamopd.envs.demos.generate_demos` writes, so everything that reads
demos (``wamopd release --demos FILE.h5`` included) reads it.

**Writing** (:func:`export_maniskill_demos`). A demonstrations folder becomes a
ManiSkill pair written by ManiSkill's own ``RecordEpisode``: each episode's relative
targets are turned back into absolute ``pd_joint_pos`` targets and replayed in a
state-only env under the wrapper, so the file carries ManiSkill's layout, its env
states and its own success labels, and ManiSkill's tools (``replay_trajectory``,
``ManiSkillTrajectoryDataset``) read it.
"""

from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from torchrl_wamopd.envs.demos import replay_demo
from torchrl_wamopd.envs.trajectory_files import (
    CONTROL_MODE,
    TrajectoryEpisode,
    TrajectoryFile,
    TrajectoryFileError,
    file_sha256,
    json_path_of,
    read_trajectory_file,
)
from torchrl_wamopd.utils.checks import DEMO_SEEDS
from torchrl_wamopd.utils.io import atomic_write_json

__all__ = ["INITIAL_STATE_TOLERANCE", "export_maniskill_demos", "import_maniskill_demos"]

INITIAL_STATE_TOLERANCE = 1e-4
"""Largest difference of any env-state entry after the reset that still counts as the same scene."""


def _flat_state(state: dict, prefix: str = "") -> dict[str, np.ndarray]:
    """``{"actors/cube": [..., D], ...}`` of a (nested) env-state dict (tensors or arrays)."""
    out = {}
    for k, v in state.items():
        if isinstance(v, dict):
            out.update(_flat_state(v, f"{prefix}{k}/"))
        else:
            out[f"{prefix}{k}"] = np.asarray(v.cpu() if isinstance(v, torch.Tensor) else v)
    return out


def _live_state(env) -> dict[str, np.ndarray]:
    return {k: v.reshape(-1) for k, v in _flat_state(env.unwrapped.get_state_dict()).items()}


def _position_error(live: dict, recorded: dict, step: int) -> float:
    """Largest object-position distance (m) between the live state and ``recorded[step]``."""
    errs = [
        float(np.linalg.norm(live[k][:3] - recorded[k][step][:3]))
        for k in live
        if k.startswith("actors/")
    ]
    return max(errs, default=0.0)


def _file_success(tfile: TrajectoryFile, ep: TrajectoryEpisode) -> bool | None:
    per_step = tfile.success(ep)
    if per_step is not None and per_step.size:
        return bool(per_step.any())
    return ep.success


def _skip_reason(ep: TrajectoryEpisode, limit: int) -> str | None:
    """Why an episode is not replayed at all (``None``: it is)."""
    if ep.seed is None:
        return "no reset seed in the file"
    if ep.reset_options:
        return f"reset options {ep.reset_options!r} (the project's env resets from a seed only)"
    if ep.elapsed_steps > limit:
        return f"{ep.elapsed_steps} control steps, over the limit of {limit}"
    if ep.elapsed_steps == 0:
        return "no actions"
    return None


def _replay(env, tfile: TrajectoryFile, ep: TrajectoryEpisode, report: dict):
    """Replay one episode through the project's env; its transitions or ``None``."""
    targets = torch.from_numpy(tfile.actions(ep))
    states = tfile.env_states(ep)
    recorded = _flat_state(states) if states is not None else None
    td = env.reset(seed=int(ep.seed))
    if recorded is not None:
        live = _live_state(env)
        if set(live) != set(recorded):
            report["reason"] = (
                f"the scene differs: the file's states hold {sorted(recorded)}, the project's "
                f"env {sorted(live)}"
            )
            return None
        err0 = max(float(np.abs(live[k] - recorded[k][0].reshape(-1)).max()) for k in live)
        report["initial_state_error"] = err0
        if err0 > INITIAL_STATE_TOLERANCE:
            report["reason"] = (
                f"the scene after reset(seed={ep.seed}) differs from the file's env_states[0] by "
                f"{err0:.3g} (recorded with other env_kwargs or another sim backend?)"
            )
            return None
    drift, T = 0.0, targets.shape[0]

    def track_drift(env) -> None:
        nonlocal drift
        n = int(env.unwrapped.elapsed_steps.reshape(-1)[0])
        if n <= T:
            drift = max(drift, _position_error(_live_state(env), recorded, n))

    track = track_drift if recorded is not None else None
    traj, success = replay_demo(env, targets, int(ep.seed), reset_td=td, on_step=track)
    report["replay_success"] = success
    report["max_position_error_m"] = drift if recorded is not None else None
    if report["replay_success"] != report["file_success"]:
        report["reason"] = (
            f"the replay {'succeeds' if report['replay_success'] else 'fails'}, the file's "
            f"episode {'succeeds' if report['file_success'] else 'fails'}"
        )
        return None
    return traj


def _summary(reports: list[dict], limit: int = 5) -> str:
    bad = [r for r in reports if r["reason"] is not None]
    text = "; ".join(f"episode {r['episode_id']}: {r['reason']}" for r in bad[:limit])
    return text + (f"; ... ({len(bad) - limit} more)" if len(bad) > limit else "")


def import_maniskill_demos(
    path: str | Path,
    *,
    out_dir: str | Path,
    task: str | None = None,
    num_episodes: int | None = None,
    action_chunk: int = 8,
    image_size: int = 64,
    camera_fov: float | None = None,
    max_steps: int = 400,
    seed_range: range | None = DEMO_SEEDS,
    progress: bool = True,
) -> TensorDictReplayBuffer:
    """Replay a ManiSkill trajectory file into a demonstrations folder of the project.

    The file's episodes are tried in order until ``num_episodes`` have reproduced
    (module docstring); each stored episode is the macro-step transitions the
    project's env produced, as :func:`~torchrl_wamopd.envs.demos.generate_demos`
    stores them (``"scene_seed"`` is the episode's reset seed).

    Args:
        path: the ``.h5`` file (its ``.json`` beside it).

    Keyword Args:
        out_dir: the folder to write (must not hold demos already).
        task: the task the file must be of (``None``: the file's ``env_id``).
        num_episodes: episodes to store (``None``: every episode that reproduces).
        action_chunk: control actions per macro-step, ``H``.
        image_size: rendered frame size.
        camera_fov: camera field of view in radians (``None``: the task's).
        max_steps: control-step limit of the replay; longer episodes are skipped.
        seed_range: the range every reset seed must lie in (default: the demo split).
        progress: show a progress bar.

    Returns:
        The stored transitions, as :func:`~torchrl_wamopd.envs.demos.load_demos` gives them.

    Raises:
        TrajectoryFileError: the pair is unusable (see
            :func:`~torchrl_wamopd.envs.trajectory_files.read_trajectory_file`; episodes
            not in ``pd_joint_pos`` included), its actions are not the width of the
            task's, or fewer than ``num_episodes`` (at least one) episodes reproduce; the
            message names the file and, for the last, why each episode was left out.
        ValueError: ``out_dir`` already holds demonstrations.

    Examples:
        >>> import json, tempfile, h5py
        >>> folder = tempfile.mkdtemp()
        >>> h5py.File(folder + "/pull.h5", "w").close()
        >>> _ = open(folder + "/pull.json", "w").write(json.dumps(
        ...     {"env_info": {"env_id": "PullCube-v1", "env_kwargs": {}}, "episodes": []}))
        >>> import_maniskill_demos(folder + "/pull.h5", out_dir=folder + "/d", task="PushCube-v1")
        Traceback (most recent call last):
        ...
        torchrl_wamopd.envs.trajectory_files.TrajectoryFileError: ManiSkill trajectory file .../pull.h5: recorded in 'PullCube-v1', the config's task is 'PushCube-v1'
    """
    from tqdm.auto import tqdm

    from torchrl_wamopd.envs.demos import _META, _replay_limit, _write_buffer, load_demos
    from torchrl_wamopd.envs.maniskill import ManiSkillEnv

    if num_episodes is not None and num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1 or None, got {num_episodes}")
    tfile = read_trajectory_file(path, task=task, control_mode=CONTROL_MODE, seed_range=seed_range,
                                 min_episodes=num_episodes or 1)  # fmt: skip
    task, out_dir = tfile.env_id, Path(out_dir)
    if (out_dir / _META).exists():
        raise ValueError(f"{out_dir} already holds demonstrations ({_META}); pick a new out_dir")
    t0, limit = time.perf_counter(), _replay_limit(task, max_steps)
    wanted = len(tfile.episodes) if num_episodes is None else num_episodes
    env, episodes, reports = None, [], []
    bar = tqdm(total=wanted, desc=f"replay {Path(path).name}", disable=not progress)
    try:
        for ep in tfile.episodes:
            if len(episodes) >= wanted:
                break
            file_success = _file_success(tfile, ep)
            report = dict(episode_id=ep.episode_id, seed=ep.seed, control_steps=ep.elapsed_steps,
                          file_success=file_success, replay_success=None,
                          initial_state_error=None, max_position_error_m=None, replayed=False,
                          reason=None)  # fmt: skip
            reports.append(report)
            report["reason"] = _skip_reason(ep, limit)
            if report["reason"] is None and file_success is False:
                report["reason"] = "unsuccessful in the file (not a demonstration)"
            if report["reason"] is not None:
                continue
            if env is None:  # built at the first episode to replay (building costs seconds)
                env = ManiSkillEnv(task, obs_mode="rgb", image_size=image_size,
                                   camera_fov=camera_fov, action_chunk=action_chunk,
                                   control_mode=CONTROL_MODE, relative_actions=True,
                                   max_episode_steps=limit)  # fmt: skip
                if env.action_dim != tfile.action_dim:
                    raise TrajectoryFileError(
                        path, f"actions of width {tfile.action_dim}, {task}'s {CONTROL_MODE} "
                              f"actions have {env.action_dim} (another robot?)"
                    )  # fmt: skip
            report["replayed"] = True
            traj = _replay(env, tfile, ep, report)
            if traj is not None:
                n = traj.shape[0]
                traj.set("episode", torch.full((n,), len(episodes), dtype=torch.int64))
                traj.set("macro_step", torch.arange(n, dtype=torch.int64))
                episodes.append(traj)
                bar.update(1)
    finally:
        bar.close()
        if env is not None:
            env.close()
    unsuccessful = sum(1 for r in reports if r["reason"] and r["reason"].startswith("unsuccessful"))
    if len(episodes) < (1 if num_episodes is None else num_episodes):
        raise TrajectoryFileError(
            path,
            f"{len(episodes)} of {len(tfile.episodes)} episodes reproduce as demonstrations in "
            f"the project's {task} env, {wanted if num_episodes else 'at least 1'} wanted: "
            + _summary(reports),
        )
    data = torch.cat(episodes, 0)
    _write_buffer(data, out_dir)
    drifts = [r["max_position_error_m"] for r in reports if r["max_position_error_m"] is not None]
    meta = dict(
        task=task,
        num_episodes=len(episodes),
        num_transitions=int(data.shape[0]),
        action_chunk=action_chunk,
        image_size=image_size,
        camera_fov=camera_fov,
        control_mode=CONTROL_MODE,
        relative_actions=True,
        max_steps=max_steps,
        demo_file=str(path),
        first_seed=None,
        scene_seeds=[int(e["scene_seed"][0]) for e in episodes],
        control_steps=[int(e["action_mask"].sum()) for e in episodes],
        planner_successes=None,
        planner_failures=None,
        replay_successes=len(episodes),
        replay_failures=sum(1 for r in reports if r["replayed"] and r["reason"] is not None),
        attempts=len(reports),
        seconds=time.perf_counter() - t0,
        source=dict(
            type="maniskill_trajectory",
            file=str(path),
            json=str(tfile.json_path),
            sha256=file_sha256(path),
            env_id=tfile.env_id,
            env_kwargs=tfile.env_kwargs,
            source_type=tfile.source_type,
            source_desc=tfile.source_desc,
            episodes_in_file=len(tfile.episodes),
            episodes_tried=len(reports),
            reproduced=len(episodes),
            unsuccessful_in_file=unsuccessful,
            not_reproduced=[r["episode_id"] for r in reports if r["replayed"] and r["reason"]],
            max_position_error_m=max(drifts, default=None),
            episodes=reports,
        ),
    )
    atomic_write_json(out_dir / _META, meta)  # last: a demos.json means a whole set
    return load_demos(out_dir)


def _absolute_targets(episode: TensorDict, arm: slice, joints: torch.Tensor) -> torch.Tensor:
    """An episode's absolute joint targets ``[T, A]`` (padding dropped) from its macro-steps."""
    order = torch.argsort(episode["macro_step"])
    action = episode["action"][order].clone()
    if action.dim() == 2:  # action_chunk 1: [n, A]
        action = action.unsqueeze(1)
    start = episode["proprio"][order][:, joints]
    action[..., arm] += start.unsqueeze(1)
    mask = episode.get("action_mask", None)
    mask = torch.ones(action.shape[:2], dtype=torch.bool) if mask is None else mask[order]
    return action.reshape(-1, action.shape[-1])[mask.reshape(-1)]


def export_maniskill_demos(
    demos_dir: str | Path,
    out_path: str | Path,
    *,
    source_type: str | None = None,
    source_desc: str | None = None,
    obs_mode: str = "state",
    overwrite: bool = False,
    progress: bool = True,
) -> dict:
    """Write a demonstrations folder as a ManiSkill trajectory pair (``.h5`` + ``.json``).

    Each episode's absolute ``pd_joint_pos`` targets are replayed from its scene seed in
    a state-only env wrapped in ManiSkill's own ``RecordEpisode``, stopping where the
    project's env stopped (termination or the step limit); the file is ManiSkill's
    output, moved into place once complete (the ``.json`` last).

    Args:
        demos_dir: a folder of :func:`~torchrl_wamopd.envs.demos.generate_demos` or
            :func:`import_maniskill_demos` (relative ``pd_joint_pos`` actions).
        out_path: the ``.h5`` to write; its ``.json`` goes beside it.

    Keyword Args:
        source_type: the file's ``source_type`` (default: ``"motionplanning"`` for
            planner demos, else the imported file's own).
        source_desc: the file's ``source_desc`` (default: where the demos came from).
        obs_mode: the observations the file records (``"state"``: what ManiSkill's
            ``ManiSkillTrajectoryDataset`` loads; ``"none"``: none).
        overwrite: replace an existing pair.
        progress: show a progress bar.

    Returns:
        ``{"path", "json_path", "episodes", "control_steps", "success_mismatches"}``:
        the last lists the demo episodes whose success ManiSkill's replay did not
        confirm (expected empty).

    Raises:
        ValueError: ``demos_dir`` holds no demos, or demos in another action convention.
        FileExistsError: the pair exists and ``overwrite`` is ``False``.

    Examples:
        >>> export_maniskill_demos("/nonexistent/demos", "/tmp/out.h5")
        Traceback (most recent call last):
        ...
        ValueError: no demonstrations at /nonexistent/demos (missing /nonexistent/demos/demos.json)
    """
    import gymnasium as gym
    from mani_skill.utils.wrappers import RecordEpisode
    from tqdm.auto import tqdm

    from torchrl_wamopd.envs.demos import _replay_limit, load_demos, read_demo_metadata
    from torchrl_wamopd.envs.maniskill import check_task_assets

    meta = read_demo_metadata(demos_dir)
    if meta.get("control_mode") != CONTROL_MODE or meta.get("relative_actions") is not True:
        raise ValueError(
            f"demos at {demos_dir} have control_mode={meta.get('control_mode')!r}, "
            f"relative_actions={meta.get('relative_actions')!r}; the export needs "
            f"{CONTROL_MODE!r} relative actions"
        )
    out_path = Path(out_path)
    if out_path.suffix != ".h5":
        raise ValueError(f"out_path {out_path} must end in .h5 (ManiSkill's trajectory files)")
    json_path = json_path_of(out_path)
    if not overwrite and (out_path.exists() or json_path.exists()):
        raise FileExistsError(f"{out_path} or {json_path.name} exists; pass overwrite=True")
    data = load_demos(demos_dir)[:]
    task = meta["task"]
    if source_type is None:
        source_type = (meta.get("source") or {}).get("source_type") or (
            "motionplanning" if meta.get("demo_file") is None else None
        )
    if source_desc is None:
        source_desc = (f"torchrl_wamopd demonstrations {demos_dir} (macro-steps of "
                       f"{meta.get('action_chunk')} relative targets), as absolute "
                       f"{CONTROL_MODE} targets")  # fmt: skip
    check_task_assets(task)
    import mani_skill.envs  # noqa: F401

    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp_name = f".{out_path.stem}.{uuid.uuid4().hex[:8]}.tmp"
    env = gym.make(task, obs_mode=obs_mode, control_mode=CONTROL_MODE, render_backend="none",
                   sim_backend="physx_cpu",
                   max_episode_steps=_replay_limit(task, int(meta.get("max_steps", 400))))  # fmt: skip
    controller = env.unwrapped.agent.controller
    start, end = controller.action_mapping["arm"]
    arm, joints = slice(start, end), controller.controllers["arm"].active_joint_indices.cpu()
    rec = RecordEpisode(env, str(out_path.parent), trajectory_name=tmp_name, save_video=False,
                        source_type=source_type, source_desc=source_desc)  # fmt: skip
    ids = torch.unique(data["episode"]).tolist()
    mismatches, steps = [], []
    try:
        for i in tqdm(ids, desc=f"export {out_path.name}", disable=not progress):
            episode = data[data["episode"] == i]
            targets = _absolute_targets(episode, arm, joints).numpy()
            rec.reset(seed=int(episode["scene_seed"][0]))
            success, n = False, 0
            for target in targets:
                _, _, terminated, truncated, info = rec.step(target)
                n += 1
                success = success or bool(torch.as_tensor(info["success"]).any())
                if bool(torch.as_tensor(terminated).any() | torch.as_tensor(truncated).any()):
                    break
            steps.append(n)
            want = bool(episode["next", "info", "success"][torch.argmax(episode["macro_step"])])
            if success != want:
                mismatches.append(int(i))
    finally:
        rec.close()  # (RecordEpisode writes the last episode and the .json here)
    tmp_h5 = out_path.parent / f"{tmp_name}.h5"
    os.replace(tmp_h5, out_path)
    os.replace(json_path_of(tmp_h5), json_path)  # last: the .json names the episodes
    return dict(path=str(out_path), json_path=str(json_path), episodes=len(ids),
                control_steps=steps, success_mismatches=mismatches)  # fmt: skip
