"""Per-task choices: task conditioning, progress measure and motion planner.

The registry says, for each ManiSkill task we support first-class, what enters
``"task_cond"`` (what the camera cannot show, never the object's true pose), how
``("info", "progress")`` is measured, and which ManiSkill motion-planning
solution generates its demonstrations. Unregistered tasks still run in
:class:`~torchrl_wamopd.envs.ManiSkillEnv`: their ``"task_cond"`` is zeros and
their progress is NaN.

| task | task_cond (G = 3 unless noted) | progress: fractional reduction of | planner |
|---|---|---|---|
| PickCube-v1 | goal position (the goal marker is hidden from the camera) | cube-to-goal distance (3-D) | ``solvePickCube`` |
| PushCube-v1 | zeros (the goal region is visible) | cube-to-goal distance (x-y) | ``solvePushCube`` |
| StackCube-v1 | zeros (both cubes are visible) | cube A to its stacked pose on cube B (3-D) | ``solveStackCube`` |
| PullCube-v1 | zeros (the goal region is visible) | cube-to-goal distance (x-y) | ``solvePullCube`` |
| LiftPegUpright-v1 | zeros (upright is the only goal) | peg tilt ``1 - |cos|`` from vertical plus its height error | ``solveLiftPegUpright`` |
| PlaceSphere-v1 | zeros (the bin is visible) | sphere to its resting pose in the bin (3-D) | ``solvePlaceSphere`` |
| DrawTriangle-v1 | G = 6: the goal triangle's three corners (x, y) in drawing order (the outline is visible, but its three-fold symmetry hides which corner the demos start from, and one corner alone leaves the turn open) | uncovered fraction of the goal outline's 153 points | ``solveDrawTriangle`` |
| DrawSVG-v1 | zeros (the goal outline is visible) | uncovered fraction of the goal outline's points | ``solveDrawSVG`` |
| PokeCube-v1 | zeros (the goal region is visible) | cube-to-goal distance (x-y) | none: demos from a PPO expert (``wamopd ppo-demos``) |
| RollBall-v1 | zeros (the goal region is visible) | ball-to-goal distance (x-y) | none: demos from a PPO expert (``wamopd ppo-demos``) |

The drawing tasks use ManiSkill's ``panda_stick`` robot (7 arm joints, no gripper: the
stick is its end effector), so nothing is grasped. They keep one paint dot per
control step in fixed-size buffers, so an episode may not exceed 300 (DrawTriangle)
or 500 (DrawSVG, whose outline needs ``svgpathtools``) control steps
(``TaskSpec.max_control_steps``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchrl_wamopd.envs.compat import cpu_positions

TASK_COND_DIM = 3
"""Default width G of ``"task_cond"`` (zeros where nothing is hidden); ``TaskSpec.task_cond_dim``."""


@dataclass(frozen=True)
class TaskSpec:
    """What the env exposes for one task.

    Attributes:
        task_cond: maps the unwrapped ManiSkill env to a ``[B, G]`` tensor of
            hidden task information (``G = task_cond_dim``), or ``None`` for zeros.
        distance: maps ``(unwrapped env, task_cond [B, G])`` to a ``[B]``
            object-to-goal distance (``task_cond`` is this step's, so a goal it
            holds is not read twice); progress is ``clamp(1 - d / d_reset, 0, 1)``.
            ``None``: progress is NaN.
        planner: name of the solver in ``mani_skill.examples.motionplanning.panda.solutions``
            (``None``: no demonstrations).
        description: what ``task_cond`` and progress mean, in words.
        any_array: ignored, kept so that specs written for earlier versions still
            build (task functions once had a numpy variant for one CPU env; every
            task function is now a torch function, on any sim).
        task_cond_dim: width G of ``"task_cond"`` (default :data:`TASK_COND_DIM`).
        max_control_steps: the longest episode the ManiSkill task itself can run
            (``None``: no limit); :class:`~torchrl_wamopd.envs.ManiSkillEnv` refuses a
            longer ``max_episode_steps``.
    """

    task_cond: Callable[[object], torch.Tensor] | None = None
    distance: Callable[[object], torch.Tensor] | None = None
    planner: str | None = None
    description: str = ""
    any_array: bool = False
    max_control_steps: int | None = None
    task_cond_dim: int = TASK_COND_DIM


def actor_position(actor) -> torch.Tensor:
    """``[B, 3]`` world position of a ManiSkill actor, equal to ``actor.pose.p``, a fresh tensor.

    On the CPU sim this reads the SAPIEN entities' poses directly
    (:func:`~torchrl_wamopd.envs.compat.cpu_positions`), which skips the full
    :class:`~mani_skill.utils.structs.Pose` (and its quaternion) that ``actor.pose``
    builds; these are read on every env step.

    Examples:
        >>> import gymnasium as gym, mani_skill.envs
        >>> env = gym.make("PushCube-v1", render_backend="none"); _ = env.reset(seed=0)
        >>> cube = env.unwrapped.obj
        >>> bool((actor_position(cube) == cube.pose.p).all())
        True
        >>> env.close()
    """
    if actor.scene.gpu_sim_enabled:
        return actor.pose.p.clone()  # (fresh on both sims: callers may edit it)
    return torch.from_numpy(cpu_positions(actor))  # (the CPU sim's tensors live on the CPU)


def _norm(x: torch.Tensor) -> torch.Tensor:
    # (not ``linalg.vector_norm``: this order of float32 operations is what every
    # progress value written so far was computed with)
    return (x * x).sum(-1) ** 0.5


def _ball_distance(env, _cond=None):
    delta = actor_position(env.ball) - actor_position(env.goal_region)
    return _norm(delta[..., :2])


def _poke_distance(env, _cond=None):
    delta = actor_position(env.cube) - actor_position(env.goal_region)
    return _norm(delta[..., :2])


def _pick_goal(env):
    return actor_position(env.goal_site)


def _pick_distance(env, goal):
    return _norm(actor_position(env.cube) - goal)  # task_cond is the goal


def _push_distance(env, _cond=None):
    delta = actor_position(env.obj) - actor_position(env.goal_region)
    return _norm(delta[..., :2])


def _stack_distance(env, _cond=None):
    target = actor_position(env.cubeB)
    target[..., 2] += 2 * float(env.cube_half_size[..., 2])
    return _norm(actor_position(env.cubeA) - target)


def _peg_upright_distance(env, _cond=None):
    # tilt of the peg's long (x) axis from vertical, 0 when upright, plus the
    # height error of its centre above the table (ManiSkill's success terms).
    pose = env.peg.pose
    qw, qx, qy, qz = pose.q.unbind(-1)
    axis_z = 2 * (qx * qz - qw * qy)  # z-component of R @ (1, 0, 0)
    height = (pose.p[..., 2] - float(env.peg_half_length)).abs()
    return (1 - axis_z.abs()) + height


def _place_sphere_distance(env, _cond=None):
    # ManiSkill's success pose: the sphere resting on the bin's bottom block.
    target = actor_position(env.bin)
    target[..., 2] = target[..., 2] + float(env.radius) + float(env.block_half_size[0])
    return _norm(actor_position(env.obj) - target)


def _draw_corners(env):
    # The planner draws vertex 0 -> 1 -> 2 -> 0. The outline looks the same turned by
    # 120 degrees, so the frames cannot tell which vertex comes first, and a start
    # vertex alone leaves the turn open (teachers given only vertex 0 ignored their
    # frames and traced an average triangle). So the goal is the three corners (x, y)
    # in drawing order, like PickCube's hidden goal position; z is the canvas height.
    corners = env.vertices[:, :, :2].float()
    return corners.reshape(corners.shape[0], -1)


def _draw_uncovered(env, _cond=None):
    # ManiSkill's drawing tasks mark each point of the goal outline once a paint dot
    # lands near it (DrawTriangle: 153 points, 2.5 cm; DrawSVG: 10 cm); success is
    # all of them. This is 1 - the covered fraction.
    return 1 - env.ref_dist.float().mean(-1)


TASKS: dict[str, TaskSpec] = {
    "PickCube-v1": TaskSpec(
        task_cond=_pick_goal,
        distance=_pick_distance,
        planner="solvePickCube",
        description="task_cond = goal position (hidden marker); progress = cube-to-goal",
    ),
    "PushCube-v1": TaskSpec(
        distance=_push_distance,
        planner="solvePushCube",
        description="task_cond = zeros (goal visible); progress = cube-to-goal in x-y",
    ),
    "StackCube-v1": TaskSpec(
        distance=_stack_distance,
        planner="solveStackCube",
        description="task_cond = zeros; progress = cube A to its pose on top of cube B",
    ),
    "PullCube-v1": TaskSpec(
        distance=_push_distance,
        planner="solvePullCube",
        description="task_cond = zeros (goal visible); progress = cube-to-goal in x-y",
    ),
    "LiftPegUpright-v1": TaskSpec(
        distance=_peg_upright_distance,
        planner="solveLiftPegUpright",
        description="task_cond = zeros; progress = peg tilt from vertical + height error",
    ),
    "PlaceSphere-v1": TaskSpec(
        distance=_place_sphere_distance,
        planner="solvePlaceSphere",
        description="task_cond = zeros (bin visible); progress = sphere to its pose in the bin",
    ),
    "DrawTriangle-v1": TaskSpec(
        task_cond=_draw_corners,
        task_cond_dim=6,
        distance=_draw_uncovered,
        planner="solveDrawTriangle",
        max_control_steps=300,
        description="task_cond = the goal triangle's corners (x, y) in drawing order; progress = fraction of the outline drawn",
    ),
    "DrawSVG-v1": TaskSpec(
        distance=_draw_uncovered,
        planner="solveDrawSVG",
        max_control_steps=500,
        description="task_cond = zeros (goal outline visible); progress = fraction of the outline drawn",
    ),
    "PokeCube-v1": TaskSpec(
        distance=_poke_distance,
        description="task_cond = zeros (goal visible); progress = cube-to-goal in x-y; no planner",
    ),
    "RollBall-v1": TaskSpec(
        distance=_ball_distance,
        description="task_cond = zeros (goal visible); progress = ball-to-goal in x-y; no planner",
    ),
}
"""Registry of first-class tasks. Add an entry to give a new task conditioning,
progress and demonstrations.

Examples:
    >>> from torchrl_wamopd.envs.tasks import TASKS
    >>> sorted(TASKS)
    ['DrawSVG-v1', 'DrawTriangle-v1', 'LiftPegUpright-v1', 'PickCube-v1', 'PlaceSphere-v1',
     'PokeCube-v1', 'PullCube-v1', 'PushCube-v1', 'RollBall-v1', 'StackCube-v1']
    >>> TASKS["PickCube-v1"].planner
    'solvePickCube'
"""


def get_task_spec(task: str) -> TaskSpec:
    """The registered :class:`TaskSpec` of ``task``, or an empty one (zeros / NaN).

    Examples:
        >>> get_task_spec("PushCube-v1").planner
        'solvePushCube'
        >>> get_task_spec("TurnFaucet-v1").distance is None
        True
    """
    return TASKS.get(task, TaskSpec())
