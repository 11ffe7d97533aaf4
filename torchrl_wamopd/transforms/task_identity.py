"""TaskIdentity: which task of a multi-task WAM an env or a demo belongs to, in ``"task_cond"``.

A multi-task World Action Model (one codec, one teacher, one student over several
tasks; ``WAMConfig.tasks``) reads ``"task_cond"`` as the task's own conditioning
(:mod:`~torchrl_wamopd.envs.tasks`, ``G`` entries) followed by a one-hot of the task's
index in ``WAMConfig.tasks``, so ``task_cond_dim = G + len(tasks)``. The same function
writes it into demos (:func:`append_task_identity`) and, as a transform, into every
observation of a :class:`~torchrl_wamopd.transforms.WAMEnv` (:class:`TaskIdentity`), so
training contexts and roll-outs always agree.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_wamopd.utils.checks import check_tasks

__all__ = ["TaskIdentity", "append_task_identity", "task_one_hot"]


def _index(task: str, tasks: Sequence[str]) -> int:
    tasks = list(check_tasks(tasks, "tasks"))
    if task not in tasks:
        raise ValueError(f"task {task!r} is not one of the multi-task WAM's tasks {tasks}")
    return tasks.index(task)


def task_one_hot(task: str, tasks: Sequence[str]) -> torch.Tensor:
    """The ``[len(tasks)]`` float one-hot of ``task`` among ``tasks``.

    Raises:
        ValueError: ``task`` is not in ``tasks``, or ``tasks`` has fewer than two or repeats.

    Examples:
        >>> task_one_hot("PullCube-v1", ["PushCube-v1", "PullCube-v1"])
        tensor([0., 1.])
        >>> task_one_hot("PickCube-v1", ["PushCube-v1", "PullCube-v1"])
        Traceback (most recent call last):
        ...
        ValueError: task 'PickCube-v1' is not one of the multi-task WAM's tasks ['PushCube-v1', 'PullCube-v1']
    """
    out = torch.zeros(len(tasks))
    out[_index(task, tasks)] = 1.0
    return out


def append_task_identity(
    data: TensorDictBase, task: str, tasks: Sequence[str], *, key="task_cond"
) -> TensorDictBase:
    """``data`` with ``task``'s one-hot appended to every ``key`` entry (in place; returned).

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"task_cond": torch.zeros(2, 3)}, [2])
        >>> append_task_identity(td, "PushCube-v1", ["PushCube-v1", "PullCube-v1"])["task_cond"][0]
        tensor([0., 0., 0., 1., 0.])
    """
    if key not in data.keys(True, True):
        raise KeyError(f"append_task_identity: no {key!r} entry to append the task's one-hot to")
    cond = data.get(key)
    hot = task_one_hot(task, tasks).to(device=cond.device, dtype=cond.dtype)
    data.set(key, torch.cat([cond, hot.expand(*cond.shape[:-1], hot.numel())], -1))
    return data


class TaskIdentity(Transform):
    """Append the env's task's one-hot (among a multi-task WAM's ``tasks``) to ``"task_cond"``.

    Runs on reset and step observations and widens ``"task_cond"``'s spec by
    ``len(tasks)``; :func:`~torchrl_wamopd.transforms.make_wam_env` puts it first when
    the model's ``WAMConfig.tasks`` is set.

    Args:
        task: the env's task.
        tasks: the multi-task WAM's tasks, in its order.

    Examples:
        >>> from tensordict import TensorDict
        >>> t = TaskIdentity("PullCube-v1", ["PushCube-v1", "PullCube-v1"])
        >>> t(TensorDict({"task_cond": torch.zeros(1, 3)}, [1]))["task_cond"].tolist()
        [[0.0, 0.0, 0.0, 0.0, 1.0]]
    """

    def __init__(self, task: str, tasks: Sequence[str]):
        super().__init__(in_keys=["task_cond"], out_keys=["task_cond"])
        self.register_buffer("one_hot", task_one_hot(task, tasks))
        self.task, self.tasks = task, tuple(tasks)

    def _apply_transform(self, cond: torch.Tensor) -> torch.Tensor:
        hot = self.one_hot.to(device=cond.device, dtype=cond.dtype)
        return torch.cat([cond, hot.expand(*cond.shape[:-1], hot.numel())], -1)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if "task_cond" not in observation_spec.keys():
            raise KeyError(
                "TaskIdentity: the env has no 'task_cond' observation (build it with task_info=True)"
            )
        spec = observation_spec["task_cond"]
        shape = (*spec.shape[:-1], spec.shape[-1] + len(self.tasks))
        observation_spec["task_cond"] = Unbounded(shape=shape, dtype=spec.dtype, device=spec.device)
        return observation_spec
