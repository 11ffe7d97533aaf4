"""Demonstrations from ManiSkill's motion planners, replayed into the env's format.

Pipeline (one scene seed at a time):

1. **Plan.** ManiSkill's panda motion-planning solution runs in a state-free
   ``pd_joint_pos`` env (no rendering) and we record the per-step joint targets
   it sends (``[T, 8]``: 7 arm joints + gripper). A plan that raises, returns
   ``-1`` or does not end in success is counted as a *planner failure*.
2. **Replay.** The targets are replayed through
   ``ManiSkillEnv(task, obs_mode="rgb", action_chunk=H, relative_actions=True)``
   with the same scene seed, ``H`` targets per macro-step, converted to arm
   deltas from the joint positions at each chunk start (gripper absolute), so
   the replayed absolute targets equal the planner's. The last chunk is padded
   by holding the final target; ``"action_mask"`` ``[H]`` is ``False`` on padding.
   Only episodes whose replay succeeds are stored (else a *replay failure*).
3. **Store.** Exactly the macro-step transitions the rollout produced (root
   observation keys, ``"action"`` ``[H, A]``, ``"next"``, pixels included at the
   last ``"next"``) plus ``"episode"``, ``"macro_step"``, ``"scene_seed"`` (int64)
   and ``"action_mask"``, in a :class:`~torchrl.data.TensorDictReplayBuffer` over
   :class:`~torchrl.data.LazyMemmapStorage` at ``out_dir``, with ``demos.json``
   (task, chunk, counts, timings). Every file is written under a temporary name and
   renamed once complete, ``demos.json`` last: a failure part-way leaves the folder
   as it was, and a folder without ``demos.json`` is never read as a set.

Planner demos run ~70-110 control steps, longer than the tasks' 50-step limit:
both envs here use ``max_episode_steps=max_steps`` (default 400) explicitly.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer, TensorStorage
from torchrl.envs.utils import step_mdp

from torchrl_wamopd.envs.compat import repair_stick_planner
from torchrl_wamopd.envs.maniskill import ManiSkillEnv, check_task_assets
from torchrl_wamopd.envs.tasks import TASKS, get_task_spec
from torchrl_wamopd.utils.io import atomic_dir, atomic_file, atomic_write_json, writing

__all__ = ["generate_demos", "load_demos", "read_demo_metadata", "plan_demo", "DEMO_TASKS"]

DEMO_TASKS = tuple(t for t, s in TASKS.items() if s.planner is not None)
"""Tasks with a registered motion planner."""

_META = "demos.json"


class _RecordActions(gym.Wrapper):
    """Records every action the planner sends, cleared on reset."""

    def __init__(self, env):
        super().__init__(env)
        self.actions: list[np.ndarray] = []

    def reset(self, **kwargs):
        self.actions = []
        return self.env.reset(**kwargs)

    def step(self, action):
        self.actions.append(np.asarray(action, dtype=np.float32).reshape(-1).copy())
        return self.env.step(action)


def _solver(task: str):
    spec = get_task_spec(task)
    if spec.planner is None:
        raise ValueError(f"no motion planner registered for task {task!r}; have {DEMO_TASKS}")
    from mani_skill.examples.motionplanning.panda import solutions

    repair_stick_planner()  # (a no-op once done, or where ManiSkill has no such bug)
    return getattr(solutions, spec.planner)


def make_planner_env(task: str, *, max_steps: int = 400):
    """The state-free ``pd_joint_pos`` env the planner runs in (records its actions)."""
    check_task_assets(task)
    import mani_skill.envs  # noqa: F401

    env = gym.make(
        task,
        obs_mode="none",
        control_mode="pd_joint_pos",
        render_backend="none",
        sim_backend="physx_cpu",
        max_episode_steps=max_steps,
    )
    return _RecordActions(env)


def plan_demo(
    planner_env, task: str, scene_seed: int, *, max_steps: int = 400
) -> torch.Tensor | None:
    """Run the task's motion planner on one scene; its joint targets or ``None``.

    Args:
        planner_env: from :func:`make_planner_env`.
        task: the task id (selects the planner).
        scene_seed: the scene to solve.

    Keyword Args:
        max_steps: longer plans count as failures.

    Returns:
        float32 ``[T, 8]`` absolute ``pd_joint_pos`` targets, or ``None`` when the
        planner fails (error, no path, or no success at the end).

    Examples:
        >>> env = make_planner_env("PushCube-v1")
        >>> targets = plan_demo(env, "PushCube-v1", 0)
        >>> targets.shape[1], 30 < targets.shape[0] < 400
        (8, True)
        >>> env.close()
    """
    solve = _solver(task)
    try:
        # The planners print their status; keep a progress bar readable.
        with contextlib.redirect_stdout(io.StringIO()):
            res = solve(planner_env, seed=int(scene_seed), debug=False, vis=False)
    except Exception:  # noqa: BLE001  (any planner error is a failed plan)
        return None
    if isinstance(res, int) or res is None:
        return None
    info = res[-1]
    if not bool(torch.as_tensor(info["success"]).reshape(-1)[0]):
        return None
    actions = planner_env.actions
    if not actions or len(actions) > max_steps:
        return None
    return torch.from_numpy(np.stack(actions))


def replay_demo(env: ManiSkillEnv, targets: torch.Tensor, scene_seed: int, *, reset_td=None,
                on_step=None):  # fmt: skip
    """Replay absolute joint targets through a relative-action chunked env.

    Keyword Args:
        reset_td: the observation of an ``env.reset(seed=scene_seed)`` the caller already
            made (default: reset here).
        on_step: called with the env after every chunk is stepped.

    Returns:
        (transitions ``[T]`` TensorDict, success bool).
    """
    H = env.action_chunk
    arm = env.arm_slice
    td = env.reset(seed=int(scene_seed)) if reset_td is None else reset_td
    steps = []
    n_chunks = math.ceil(targets.shape[0] / H)
    for k in range(n_chunks):
        chunk = targets[k * H : (k + 1) * H]
        mask = torch.zeros(H, dtype=torch.bool)
        mask[: chunk.shape[0]] = True
        if chunk.shape[0] < H:  # pad: hold the last target
            chunk = torch.cat([chunk, chunk[-1:].expand(H - chunk.shape[0], -1)])
        action = chunk.clone()
        start = td["proprio"][0, env.arm_joints.cpu()]
        action[:, arm] -= start
        td.set("action", action.unsqueeze(0) if H > 1 else action[:1])
        td.set("action_mask", mask.unsqueeze(0))
        td = env.step(td)
        steps.append(td.clone())
        if on_step is not None:
            on_step(env)
        if td["next", "done"].any():
            break
        td = step_mdp(td, exclude_action=True)
        td.exclude("action_mask", inplace=True)
    traj = torch.cat(steps, 0)
    success = bool(traj["next", "info", "success"][-1])
    return traj, success


def _replay_limit(task: str, max_steps: int) -> int:
    limit = get_task_spec(task).max_control_steps
    return max_steps if limit is None else min(max_steps, limit)


def generate_demos(
    task: str,
    num_episodes: int,
    *,
    out_dir: str | Path,
    action_chunk: int = 8,
    image_size: int = 64,
    camera_fov: float | None = None,
    seed: int = 0,
    progress: bool = True,
    max_steps: int = 400,
    max_attempts: int | None = None,
) -> TensorDictReplayBuffer:
    """Generate ``num_episodes`` successful demonstrations of ``task`` on disk.

    Scene seeds ``seed, seed + 1, ...`` are tried in order; failed plans and failed
    replays are counted (in ``demos.json``) and skipped, never stored.

    Args:
        task: a task in :data:`DEMO_TASKS`.
        num_episodes: successful episodes to store.

    Keyword Args:
        out_dir: folder of the replay buffer (created; must not hold demos already).
        action_chunk: control actions per macro-step, ``H``.
        image_size: rendered frame size.
        camera_fov: camera field of view in radians (``None``: the task's), see
            :class:`~torchrl_wamopd.envs.ManiSkillEnv`.
        seed: first scene seed.
        progress: show a tqdm progress bar.
        max_steps: control-step limit for planning and replay (the tasks' own
            50-step limit is too short for planner demos); a task that cannot run
            that long (``TaskSpec.max_control_steps``) replays up to its own limit.
        max_attempts: scene seeds to try at most (default ``3 * num_episodes + 10``).

    Returns:
        The :class:`~torchrl.data.TensorDictReplayBuffer` of macro-step transitions
        read back from ``out_dir`` (as :func:`load_demos` gives it), one item per
        transition.

    Raises:
        ValueError: no planner for ``task``, ``out_dir`` already holds demos, or
            ``max_attempts`` seeds gave fewer than ``num_episodes`` successes.
        OSError: writing the buffer failed (e.g. a full disk); names the file.
            Every file is written under a temporary name and renamed once complete,
            so ``out_dir`` keeps what it held (``demos.json``, written last, marks a
            whole set; a torn buffer left by a killed run is replaced whole).

    Examples:
        >>> import tempfile
        >>> rb = generate_demos("PushCube-v1", 1, out_dir=tempfile.mkdtemp() + "/d",
        ...                     image_size=16, progress=False)
        >>> rb[0]["pixels"].shape, rb[0]["action"].shape
        (torch.Size([16, 16, 3]), torch.Size([8, 8]))
        >>> bool(rb[len(rb) - 1]["next", "info", "success"])
        True
    """
    from tqdm.auto import tqdm

    _solver(task)
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    out_dir = Path(out_dir)
    if (out_dir / _META).exists():
        raise ValueError(f"{out_dir} already holds demonstrations ({_META}); pick a new out_dir")
    max_attempts = 3 * num_episodes + 10 if max_attempts is None else max_attempts
    t0 = time.perf_counter()
    planner_env = make_planner_env(task, max_steps=max_steps)
    env = None  # built at the first successful plan (building costs seconds)
    episodes, stats = [], dict(planner_failures=0, replay_failures=0, attempts=0)
    plan_s = replay_s = 0.0
    bar = tqdm(total=num_episodes, desc=f"demos {task}", disable=not progress)
    scene_seed = seed
    try:
        while len(episodes) < num_episodes and stats["attempts"] < max_attempts:
            stats["attempts"] += 1
            t = time.perf_counter()
            targets = plan_demo(planner_env, task, scene_seed, max_steps=max_steps)
            plan_s += time.perf_counter() - t
            if targets is None:
                stats["planner_failures"] += 1
            else:
                t = time.perf_counter()
                if env is None:
                    env = ManiSkillEnv(
                        task,
                        obs_mode="rgb",
                        image_size=image_size,
                        camera_fov=camera_fov,
                        action_chunk=action_chunk,
                        control_mode="pd_joint_pos",
                        relative_actions=True,
                        # (a longer plan failed in the planner env already)
                        max_episode_steps=_replay_limit(task, max_steps),
                    )
                traj, ok = replay_demo(env, targets, scene_seed)
                replay_s += time.perf_counter() - t
                if ok:
                    n = traj.shape[0]
                    traj.set("episode", torch.full((n,), len(episodes), dtype=torch.int64))
                    traj.set("macro_step", torch.arange(n, dtype=torch.int64))
                    episodes.append(traj)
                    bar.update(1)
                else:
                    stats["replay_failures"] += 1
            bar.set_postfix(
                plan_fail=stats["planner_failures"], replay_fail=stats["replay_failures"]
            )
            scene_seed += 1
    finally:
        bar.close()
        planner_env.close()
        if env is not None:
            env.close()
    if len(episodes) < num_episodes:
        raise ValueError(
            f"{task}: only {len(episodes)}/{num_episodes} successful demos in {max_attempts} "
            f"scene seeds ({stats['planner_failures']} planner, {stats['replay_failures']} replay failures)"
        )
    data = torch.cat(episodes, 0)
    _write_buffer(data, out_dir)
    meta = dict(
        task=task,
        num_episodes=num_episodes,
        num_transitions=int(data.shape[0]),
        action_chunk=action_chunk,
        image_size=image_size,
        camera_fov=camera_fov,
        control_mode="pd_joint_pos",
        relative_actions=True,
        max_steps=max_steps,
        first_seed=seed,
        scene_seeds=[int(e["scene_seed"][0]) for e in episodes],
        control_steps=[int(e["action_mask"].sum()) for e in episodes],
        planner_successes=stats["attempts"] - stats["planner_failures"],
        replay_successes=num_episodes,
        seconds=time.perf_counter() - t0,
        plan_seconds=plan_s,
        replay_seconds=replay_s,
        **stats,
    )
    atomic_write_json(out_dir / _META, meta)  # last: a demos.json means a whole set
    return load_demos(out_dir)


def _write_buffer(data: TensorDict, out_dir: Path) -> None:
    """Write ``data`` as a replay buffer at ``out_dir``, each file all-or-nothing.

    The whole buffer (``storage/`` memmaps, TorchRL's bookkeeping files) is written in a
    temporary folder inside ``out_dir`` first; only once it is complete does each entry
    replace its target through :mod:`torchrl_wamopd.utils.io` (``storage/`` first). A
    failure part-way leaves ``out_dir`` as it was (e.g. the torn buffer of a killed
    run, which a later generation then replaces whole); ``demos.json``, written after
    this, is what marks a set as complete.

    Raises:
        OSError: a write failed (e.g. a full disk); names ``out_dir/storage``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".demos.", suffix=".tmp", dir=out_dir))
    try:
        with writing(out_dir / "storage"):
            rb = TensorDictReplayBuffer(
                storage=LazyMemmapStorage(data.shape[0], scratch_dir=stage / "storage")
            )
            rb.extend(data)
            rb.dumps(stage)
            del rb
        for entry in sorted(stage.iterdir(), key=lambda p: (p.name != "storage", p.name)):
            target = out_dir / entry.name
            commit = atomic_dir(target) if entry.is_dir() else atomic_file(target)
            with commit as tmp:
                os.replace(entry, tmp)  # (onto the helper's empty temporary folder / file)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def read_demo_metadata(path: str | Path) -> dict:
    """The ``demos.json`` written by :func:`generate_demos` (task, counts, timings).

    Raises:
        ValueError: ``path`` holds no (or an unreadable) ``demos.json``.
    """
    meta_path = Path(path) / _META
    if not meta_path.is_file():
        raise ValueError(f"no demonstrations at {path} (missing {meta_path})")
    try:
        return json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"corrupt demonstration metadata {meta_path}: {err}") from err


def load_demos(path: str | Path) -> TensorDictReplayBuffer:
    """Reload demonstrations written by :func:`generate_demos` (any process).

    Only the memory-mapped tensors and their JSON metadata are read, never a
    pickle: TorchRL's ``ReplayBuffer.loads`` would unpickle the folder's
    ``prefetch.pkl``, so a demonstrations folder from someone else could run code.

    Args:
        path: the ``out_dir`` given to :func:`generate_demos`.

    Returns:
        A :class:`~torchrl.data.TensorDictReplayBuffer` over a
        :class:`~torchrl.data.TensorStorage` of the memory-mapped transitions.

    Raises:
        ValueError: ``path`` is missing or its files are corrupt.

    Examples:
        >>> load_demos("/nonexistent/demos")
        Traceback (most recent call last):
        ...
        ValueError: no demonstrations at /nonexistent/demos (missing /nonexistent/demos/demos.json)
    """
    meta = read_demo_metadata(path)
    n = meta.get("num_transitions")
    try:
        data = TensorDict.load_memmap(Path(path) / "storage", allow_pickle=False)
    except Exception as err:  # noqa: BLE001  (tensordict raises many types on bad files)
        raise ValueError(f"corrupt demonstration buffer at {path}: {err}") from err
    if not isinstance(n, int) or data.batch_dims != 1 or data.shape[0] < n:
        raise ValueError(
            f"corrupt demonstration buffer at {path}: {tuple(data.shape)} stored transitions, "
            f"{_META} says {n}"
        )
    return TensorDictReplayBuffer(storage=TensorStorage(data[:n]))
