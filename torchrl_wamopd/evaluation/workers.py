"""Backends that run evaluation units in worker processes (or Ray actors) and merge them.

Each worker unpickles one :class:`~torchrl_wamopd.evaluation.runner.UnitRunner`
(policies, env factories and settings, shipped with ``cloudpickle`` so closures work),
runs torch on one thread, builds its own envs and runs the units the caller hands it,
one at a time. Because a unit's outcomes depend only on the unit (its scene seed and
its locked noise), the merged result equals the serial one.

The caller keeps the bookkeeping: it hands out units, receives each finished unit as
soon as it exists (``on_unit``, which is where the resume file is written), and on a
failure stops handing out units, collects the units the other workers are finishing
and then raises -- so a resumed evaluation loses no finished unit. A worker that dies
(killed, out of memory, a crash in the simulator) is named in the error, with its exit
code and the unit it was running.

Processes start with ``forkserver`` (default) or ``spawn``; ``fork`` is refused because
SAPIEN hangs in forked children. As with any ``multiprocessing`` program, a script that
starts workers must guard its entry point with ``if __name__ == "__main__":``.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import re
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

from torchrl_wamopd.utils.ray_utils import cluster_cpus, init_ray, require_ray, shutdown_ray

__all__ = ["BACKENDS", "EvaluationWorkerError", "run_units_process", "run_units_ray"]

BACKENDS = ("serial", "process", "ray")
_START_METHODS = ("forkserver", "spawn")
_POLL_S = 0.2
_PRELOAD = ("torch", "tensordict", "torchrl", "torchrl_wamopd.evaluation.runner")

Unit = tuple[str, int, Any]


class EvaluationWorkerError(RuntimeError):
    """An evaluation worker died (no Python exception to forward), naming it."""


def _dumps(obj: Any, what: str) -> bytes:
    import cloudpickle

    try:
        return cloudpickle.dumps(obj)
    except Exception as err:  # noqa: BLE001 -- re-raised with the reason
        raise TypeError(
            f"parallel evaluation ships {what} to its workers with cloudpickle, which failed: "
            f"{type(err).__name__}: {err}; use backend='serial' or make it picklable"
        ) from err


def _exception_payload(err: BaseException) -> bytes:
    import cloudpickle

    try:
        return cloudpickle.dumps(err)
    except Exception:  # noqa: BLE001 -- an unpicklable exception becomes a RuntimeError
        return cloudpickle.dumps(RuntimeError(f"{type(err).__name__}: {err}"))


def _single_thread(num_threads: int = 1) -> None:
    """One torch thread per worker: N workers share N cores instead of oversubscribing."""
    os.environ["OMP_NUM_THREADS"] = str(num_threads)
    os.environ["MKL_NUM_THREADS"] = str(num_threads)
    import torch

    torch.set_num_threads(num_threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set (or parallel work ran): intra-op is what matters
        pass


def _start_worker(num_threads: int) -> None:
    """A worker process's set-up: one torch thread, then the imports frozen."""
    from torchrl_wamopd.utils.gc_freeze import freeze_long_lived

    _single_thread(num_threads)
    freeze_long_lived()  # ManiSkill's gc.collect() at each scene rebuild skips them


def _worker_main(
    worker_id: int, payload: bytes, inbox: Any, outbox: Any, num_threads: int = 1
) -> None:
    """Worker loop: build the runner, then run ``(index, unit)`` items until ``None``."""
    _start_worker(num_threads)
    import cloudpickle

    from torchrl_wamopd.evaluation.runner import UnitRunner

    index = None
    runner = None
    try:
        runner = UnitRunner(**cloudpickle.loads(payload))
        outbox.put(("ready", worker_id, None, os.getpid()))
        while True:
            item = inbox.get()
            if item is None:
                break
            index, (task, seed, bank) = item
            unit = runner.run(task, seed, bank)
            outbox.put(("done", worker_id, index, unit))
            index = None
    except BaseException as err:  # noqa: BLE001 -- forwarded to the caller, who re-raises
        outbox.put(("error", worker_id, index, (_exception_payload(err), traceback.format_exc())))
    finally:
        if runner is not None:
            runner.close()


def _reraise(worker_id: int, pid: int | None, unit: Unit | None, payload) -> None:
    import cloudpickle

    blob, tb = payload
    err = cloudpickle.loads(blob)
    where = f"unit (task={unit[0]!r}, seed={unit[1]}, bank={unit[2]!r})" if unit else "start-up"
    if hasattr(err, "add_note"):
        err.add_note(f"raised in evaluation worker {worker_id} (pid {pid}) during {where}")
        err.add_note(f"worker traceback:\n{tb}")
    raise err


def run_units_process(
    runner_kwargs: dict[str, Any],
    units: Sequence[Unit],
    *,
    num_workers: int,
    on_unit: Callable[[dict], None],
    start_method: str = "forkserver",
    join_timeout_s: float = 30.0,
    num_threads: int = 1,
) -> None:
    """Run ``units`` over ``num_workers`` processes; ``on_unit`` gets each finished unit.

    Units are handed out one at a time to whichever worker is free, so a slow unit
    does not hold a shard back. Finished units arrive in completion order; the caller
    orders them.

    Args:
        runner_kwargs: keyword arguments of
            :class:`~torchrl_wamopd.evaluation.runner.UnitRunner` (pickled once).
        units: ``(task, seed, bank)`` units to run.

    Keyword Args:
        num_workers: worker processes (at most one per unit is started).
        on_unit: called in the caller's process with every finished unit dict.
        start_method: ``"forkserver"`` or ``"spawn"`` (``"fork"`` hangs with SAPIEN).
        join_timeout_s: how long to wait for a worker to exit before terminating it.
        num_threads: torch threads per worker.

    Raises:
        EvaluationWorkerError: a worker died; names it, its exit code and its unit.
        Exception: an exception raised in a worker is re-raised as is, with notes
            naming the worker and the unit and carrying the worker's traceback.

    Examples:
        >>> run_units_process({}, [], num_workers=2, on_unit=print)  # nothing to run
    """
    if start_method not in _START_METHODS:
        raise ValueError(
            f"start_method must be one of {_START_METHODS}, got {start_method!r} "
            "(fork hangs with SAPIEN)"
        )
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    units = list(units)
    if not units:
        return
    payload = _dumps(runner_kwargs, "the policies, env factories and hooks")
    ctx = mp.get_context(start_method)
    if start_method == "forkserver":
        # Workers fork from a server that has imported the torch stack once (~7 s per
        # worker here); SAPIEN is imported after the fork, in each worker. A no-op when
        # this process's fork server is already running.
        ctx.set_forkserver_preload(list(_PRELOAD))
    n = min(int(num_workers), len(units))
    outbox = ctx.Queue()
    inboxes = [ctx.Queue() for _ in range(n)]
    procs = [
        ctx.Process(
            target=_worker_main,
            args=(i, payload, inboxes[i], outbox, int(num_threads)),
            name=f"wamopd-eval-worker-{i}",
            daemon=True,
        )
        for i in range(n)
    ]
    pending = list(enumerate(units))[::-1]  # pop() hands out units in plan order
    busy: dict[int, int] = {}  # worker -> index of its unit
    pids: dict[int, int | None] = {}
    failure: tuple | None = None  # ("error", worker, index, payload) | ("died", worker, index)
    stopped: set[int] = set()
    for i, p in enumerate(procs):
        p.start()
        pids[i] = p.pid

    def hand_out(w: int) -> None:
        if failure is None and pending:
            index, unit = pending.pop()
            busy[w] = index
            inboxes[w].put((index, unit))
        else:
            inboxes[w].put(None)
            stopped.add(w)  # told to stop: its exit is not a death

    def handle(msg) -> None:
        nonlocal failure
        kind, w, index, body = msg
        if kind == "ready":
            pids[w] = body
            hand_out(w)
        elif kind == "done":
            busy.pop(w, None)
            on_unit(body)
            hand_out(w)
        else:  # "error": the worker has stopped
            busy.pop(w, None)
            alive.discard(w)
            if failure is None:
                failure = ("error", w, index, body)

    alive = set(range(n))
    starting = set(range(n))  # a worker gets its first unit once it says it is ready
    try:
        while alive and (busy or starting or (pending and failure is None)):
            try:
                msg = outbox.get(timeout=_POLL_S)
            except queue.Empty:
                msg = None
            if msg is not None:
                starting.discard(msg[1])
                handle(msg)
                continue
            # Nothing arrived: has a worker died without a word?
            for w in sorted(alive):
                if procs[w].is_alive():
                    continue
                time.sleep(_POLL_S)  # its last message may still be in the pipe
                while True:
                    try:
                        m = outbox.get_nowait()
                    except queue.Empty:
                        break
                    starting.discard(m[1])
                    handle(m)
                if w not in alive:
                    continue  # it reported an error, handled above
                if w in stopped and w not in busy:
                    alive.discard(w)  # it finished: no unit left to hand it
                    continue
                alive.discard(w)
                starting.discard(w)
                index = busy.pop(w, None)
                if failure is None:
                    failure = ("died", w, index, procs[w].exitcode)
    finally:
        for w in range(n):
            if procs[w].is_alive():
                try:
                    inboxes[w].put(None)
                except (OSError, ValueError):
                    pass
        deadline = time.monotonic() + (join_timeout_s if failure is None else 5.0)
        for p in procs:
            p.join(timeout=max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.terminate()
                p.join(timeout=5.0)
        for q in (outbox, *inboxes):
            q.close()
            q.cancel_join_thread()
    if failure is not None:
        kind, w, index, body = failure
        unit = units[index] if index is not None else None
        if kind == "error":
            _reraise(w, pids.get(w), unit, body)
        where = (
            f"while running unit (task={unit[0]!r}, seed={unit[1]}, bank={unit[2]!r})"
            if unit
            else "before it ran any unit"
        )
        raise EvaluationWorkerError(
            f"evaluation worker {w} (pid {pids.get(w)}, process "
            f"{procs[w].name!r}) died with exit code {body} {where}; the finished units "
            "were kept (re-run with the same out_path to resume)"
        )


# ----------------------------------------------------------------------------- ray


def _require_ray():
    return require_ray("backend='ray'")


def run_units_ray(
    runner_kwargs: dict[str, Any],
    units: Sequence[Unit],
    *,
    num_workers: int,
    on_unit: Callable[[dict], None],
    num_threads: int = 1,
) -> None:
    """Run ``units`` over ``num_workers`` Ray actors (same contract as the process backend).

    Uses the running Ray cluster, or starts a local one for the call with
    :func:`~torchrl_wamopd.utils.ray_utils.init_ray` (``num_cpus=num_workers``, loopback
    address, no dashboard) and shuts it down at the end. Each actor reserves one CPU and
    runs torch on ``num_threads`` threads; units are handed out one at a time to
    whichever actor is free.

    Raises:
        ImportError: Ray is not installed (names the install command).
        ValueError: the running cluster has fewer CPUs than the actors need.
        EvaluationWorkerError: an actor died (killed, crashed); names it, its pid and
            its unit. The units other actors were finishing are reported first.
        Exception: an exception raised in an actor is re-raised as is, with notes
            naming the actor and the unit.

    Examples:
        >>> run_units_ray({}, [], num_workers=2, on_unit=print)  # nothing to run
    """
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    units = list(units)
    if not units:
        return
    ray = _require_ray()
    payload = _dumps(runner_kwargs, "the policies, env factories and hooks")
    n = min(int(num_workers), len(units))
    started = init_ray(num_cpus=n)
    try:
        cpus = cluster_cpus()
        if cpus < n:
            raise ValueError(
                f"backend='ray' starts {n} actors of one CPU each, but the running Ray "
                f"cluster has {cpus:g} CPUs: lower num_workers or start Ray with more CPUs"
            )
        _run_on_actors(ray, payload, units, n=n, on_unit=on_unit, num_threads=num_threads)
    finally:
        if started:
            shutdown_ray()


def _run_on_actors(ray, payload: bytes, units: list, *, n: int, on_unit, num_threads: int):
    @ray.remote(num_cpus=1, max_restarts=0)
    class _RayWorker:
        def __init__(self, blob: bytes, threads: int):
            import cloudpickle

            from torchrl_wamopd.evaluation.runner import UnitRunner

            _start_worker(threads)
            self.runner = UnitRunner(**cloudpickle.loads(blob))

        def pid(self) -> int:
            return os.getpid()

        def run(self, unit):
            return self.runner.run(*unit)

        def close(self) -> None:
            self.runner.close()

    ref = ray.put(payload)
    actors = [_RayWorker.remote(ref, int(num_threads)) for _ in range(n)]
    pids: dict[int, int | None] = dict.fromkeys(range(n))
    pending = list(enumerate(units))[::-1]  # pop() hands out units in plan order
    running: dict[Any, tuple[int, int | None]] = {}  # object ref -> (actor, unit index)
    for w, a in enumerate(actors):
        running[a.pid.remote()] = (w, None)  # the actor is up: hand it its first unit

    def hand_out(w: int) -> None:
        if pending:
            index, unit = pending.pop()
            running[actors[w].run.remote(unit)] = (w, index)

    failure: tuple | None = None  # (actor, unit index, exception)
    try:
        while running:
            ready, _ = ray.wait(list(running), num_returns=1)
            w, index = running.pop(ready[0])
            try:
                value = ray.get(ready[0])
            except ray.exceptions.RayActorError as err:
                failure = failure or (w, index, err)
                continue
            except ray.exceptions.RayTaskError as err:
                failure = failure or (w, index, err.as_instanceof_cause())
                continue
            if index is None:
                pids[w] = value
            else:
                on_unit(value)
            if failure is None:
                hand_out(w)
    finally:
        for a in actors:
            with contextlib.suppress(Exception):
                ray.get(a.close.remote(), timeout=10)
            with contextlib.suppress(Exception):
                ray.kill(a, no_restart=True)
    if failure is not None:
        w, index, err = failure
        unit = units[index] if index is not None else None
        where = (
            f"while running unit (task={unit[0]!r}, seed={unit[1]}, bank={unit[2]!r})"
            if unit
            else "before it ran any unit"
        )
        if isinstance(err, ray.exceptions.RayActorError):
            cause = re.sub(r"\x1b\[[0-9;]*m", "", str(err)).strip() or type(err).__name__
            raise EvaluationWorkerError(
                f"evaluation Ray actor {w} (pid {pids[w]}) died {where}; the finished "
                f"units were kept (re-run with the same out_path to resume). Ray says: {cause}"
            ) from err
        if hasattr(err, "add_note"):
            err.add_note(f"raised in evaluation Ray actor {w} (pid {pids[w]}) {where}")
        raise err
