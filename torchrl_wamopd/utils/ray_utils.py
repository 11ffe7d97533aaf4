"""Ray set-up in one place: a local cluster on the loopback address, and clear errors.

Ray is an optional extra (``pip install -e ".[ray]"``). Everything in this package that
uses it -- ``PairedSpec(backend="ray")`` and ``OPDConfig(collector_backend="ray")``
-- goes through :func:`init_ray`, which handles what was found to go wrong on one
machine:

* **no Ray**: :func:`require_ray` raises an ``ImportError`` naming the feature, the
  package and the install command;
* **no** ``local_mode``: recent Ray removed it, so a "local" run is a small real cluster
  (``ray.init(num_cpus=N)``): one raylet and one worker process per actor;
* **the outward address**: Ray registers a node on the machine's outward IP even when
  asked for ``127.0.0.1`` (it "resolves" loopback addresses). On a machine whose outward
  address is firewalled or absent that start hangs. :func:`init_ray` makes Ray pick the
  loopback address (its switch for Windows / macOS hosts, set for this process and the
  processes the cluster starts) unless ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`` is set;
* **the dashboard and usage reports**: neither is started or sent
  (``include_dashboard=False``, ``RAY_USAGE_STATS_ENABLED=0``);
* **imports in the workers**: the driver's ``sys.path`` is handed to the workers
  (``PYTHONPATH`` of the job), so anything the caller can import -- a test module, a
  script's folder -- the actors can unpickle;
* **an already running cluster** is used as it is (``ray.init`` is not called twice);
  :func:`init_ray` says whether it started one, so the caller that did can shut it down
  (:func:`local_ray` does both).

Examples:
    >>> from torchrl_wamopd.utils.ray_utils import has_ray, require_ray
    >>> isinstance(has_ray(), bool)
    True
    >>> with local_ray(num_cpus=1) as ray:  # doctest: +SKIP
    ...     ray.get(ray.remote(lambda: 1).remote())
    1
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys
from collections.abc import Iterator
from typing import Any

__all__ = ["cluster_cpus", "has_ray", "init_ray", "local_ray", "require_ray", "shutdown_ray"]

#: What to tell a user who lacks Ray.
INSTALL_HINT = "pip install -e '.[ray]' (or pip install 'ray>=2.10')"
# Ray's switch that makes a node use the loopback address (meant for Windows / macOS).
_LOOPBACK_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def has_ray() -> bool:
    """Whether Ray can be imported (without importing it)."""
    try:
        return importlib.util.find_spec("ray") is not None
    except ValueError:  # ``sys.modules["ray"] = None``: import blocked on purpose
        return False


def require_ray(feature: str = "this feature") -> Any:
    """Import and return the ``ray`` module, or raise an ``ImportError`` naming ``feature``.

    Examples:
        >>> import sys
        >>> saved = sys.modules.get("ray")
        >>> sys.modules["ray"] = None  # what an environment without Ray looks like
        >>> try:
        ...     require_ray("backend='ray'")
        ... except ImportError as err:
        ...     print(str(err).split(":")[0])
        backend='ray' needs Ray, which is not installed
        >>> del sys.modules["ray"]
        >>> if saved is not None:
        ...     sys.modules["ray"] = saved
    """
    try:
        import ray
    except ImportError as err:
        raise ImportError(f"{feature} needs Ray, which is not installed: {INSTALL_HINT}") from err
    return ray


@contextlib.contextmanager
def _loopback() -> Iterator[None]:
    """Ray's loopback switch on while the cluster starts (its processes keep it), then off.

    Left on, it would also send a later ``ray.init(address=...)`` to a real cluster
    through the loopback address.
    """
    if _LOOPBACK_SWITCH in os.environ:  # the user chose
        yield
        return
    # read by the processes the cluster starts, and by this process's ``ray``, which
    # was imported already (torchrl imports it)
    from ray._private import ray_constants

    before = ray_constants.ENABLE_RAY_CLUSTER
    os.environ[_LOOPBACK_SWITCH] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        os.environ.pop(_LOOPBACK_SWITCH, None)
        ray_constants.ENABLE_RAY_CLUSTER = before


def init_ray(
    *, num_cpus: int | None = None, log_to_driver: bool = False, **ray_init_kwargs: Any
) -> bool:
    """Connect to the running Ray cluster, or start a local one on the loopback address.

    Args:
        num_cpus: CPUs the new local cluster advertises (``None``: Ray counts them).
            Ignored when a cluster runs already.
        log_to_driver: forward the workers' stdout / stderr to this process (off: the
            simulator's start-up warnings would be printed once per actor; exceptions
            raised in actors still reach the caller).
        **ray_init_kwargs: passed to ``ray.init`` (e.g. ``address=`` to join a real
            cluster, ``object_store_memory=``).

    Returns:
        ``True`` if this call started the cluster (the caller should shut it down with
        :func:`shutdown_ray`), ``False`` if one was running.

    Raises:
        ImportError: Ray is not installed (names the install command).

    Examples:
        >>> started = init_ray(num_cpus=2)  # doctest: +SKIP
    """
    ray = require_ray("a Ray backend")
    if ray.is_initialized():
        return False
    if num_cpus is not None and (isinstance(num_cpus, bool) or int(num_cpus) < 1):
        raise ValueError(f"init_ray num_cpus must be None or an int >= 1, got {num_cpus!r}")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": log_to_driver}
    local = ray_init_kwargs.get("address") is None
    if local:
        kwargs["_node_ip_address"] = "127.0.0.1"
        if num_cpus is not None:
            kwargs["num_cpus"] = int(num_cpus)
        paths = [p for p in sys.path if p and os.path.isdir(p)]
        env_vars = {"PYTHONPATH": os.pathsep.join(paths)}
        runtime_env = dict(ray_init_kwargs.pop("runtime_env", None) or {})
        runtime_env["env_vars"] = {**env_vars, **dict(runtime_env.get("env_vars", {}))}
        kwargs["runtime_env"] = runtime_env
    kwargs.update(ray_init_kwargs)
    with _loopback() if local else contextlib.nullcontext():
        ray.init(**kwargs)
    return True


def shutdown_ray() -> None:
    """Shut the Ray cluster this process is connected to down (nothing if none)."""
    if not has_ray():
        return
    import ray

    if ray.is_initialized():
        ray.shutdown()


def cluster_cpus() -> float:
    """CPUs of the Ray cluster this process is connected to (``0.0`` if none)."""
    if not has_ray():
        return 0.0
    import ray

    return float(ray.cluster_resources().get("CPU", 0.0)) if ray.is_initialized() else 0.0


@contextlib.contextmanager
def local_ray(*, num_cpus: int | None = None, **ray_init_kwargs: Any) -> Iterator[Any]:
    """``with local_ray(num_cpus=2) as ray:`` -- :func:`init_ray`, then shut down what it started.

    A cluster that was already running is used and left running.
    """
    started = init_ray(num_cpus=num_cpus, **ray_init_kwargs)
    import ray

    try:
        yield ray
    finally:
        if started:
            shutdown_ray()
