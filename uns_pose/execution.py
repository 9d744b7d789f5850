"""Where the per-video and per-pair work runs: in this process (``local``) or as Ray tasks (``ray``).

Both executors run the same pure functions and hand back results as they finish, each tagged
with its item's index; the caller writes every result to its atomic, config-keyed cache as it
arrives, so a run that is stopped resumes from what was written and a rerun recomputes nothing.
A task that fails on bad input (:class:`UnsPoseError`) is handed back as that error — the caller
reports and skips the video, the others go on; any other error stops the run with the item's
name (:class:`TaskError`). With Ray the workers write to the same ``--out`` folder: on a cluster
it must be a shared filesystem.

    executor = make_executor(ExecutorConfig(executor="ray"))   # a local Ray on this machine
    for index, result in executor.map(prepare_video, [(v, config) for v in videos], [v.sequence for v in videos], desc="prepare"):
        ...   # the caller ticks its progress bar (uns_pose.progress) per result
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

from uns_pose.errors import UnsPoseError


@dataclass(frozen=True)
class ExecutorConfig:
    """The execution engine of the per-video and per-pair stages."""

    executor: Literal["local", "ray"] = "local"
    """``local``: one process, in order; ``ray``: Ray tasks (pip install 'uns-pose[scale]')."""
    ray_address: str | None = None
    """Ray only. None: start a Ray on this machine (stopped at exit); ``auto`` or ``HOST:PORT``: join a running cluster."""
    num_cpus: int | None = None
    """Ray only, for the Ray started here: CPUs it may use (None: all)."""
    pairs_per_task: int = 4
    """Ray only: pairs one task solves (their neural meshes are read once per task)."""
    max_in_flight: int = 0
    """Ray only: tasks submitted at a time (0: twice the cluster's CPUs), which bounds the results
    waiting in the driver's memory."""


class Executor(Protocol):
    """Runs a stage's tasks and hands back their results as they finish."""

    in_process: bool
    """True when the tasks run in the caller's process (then a stage may keep state between them)."""

    def map(self, fn: Callable, args: Sequence[tuple], names: Sequence[str], *, desc: str,
            gpu: bool = False) -> Iterator[tuple[int, object]]: ...


class LocalExecutor:
    """Every task in this process, in order."""

    in_process = True

    def map(self, fn: Callable, args: Sequence[tuple], names: Sequence[str], *, desc: str,
            gpu: bool = False) -> Iterator[tuple[int, object]]:
        """(index, ``fn(*args[index])`` or the :class:`UnsPoseError` it raised), in order; any other
        exception stops the run as a :class:`TaskError` naming ``desc`` and ``names[index]``."""
        for index, item in enumerate(args):
            try:
                yield index, fn(*item)
            except UnsPoseError as exc:
                yield index, exc
            except Exception as exc:
                raise TaskError(desc, names[index], exc) from exc


class RayExecutor:
    """Every task a Ray task (``num_gpus=1`` for GPU work when the cluster has GPUs), at most
    ``max_in_flight`` at a time, handed back as they finish."""

    in_process = False

    def __init__(self, config: ExecutorConfig):
        try:
            import ray
        except ImportError as exc:
            raise UnsPoseError("executor ray: Ray is not installed; pip install 'uns-pose[scale]' (or pip install ray)") from exc
        self.ray = ray
        if config.ray_address not in (None, "auto"):
            _check_answers(config.ray_address)
        if not ray.is_initialized():
            try:
                if config.ray_address is None:
                    # This machine only: bound to the loopback, no dashboard.
                    ray.init(num_cpus=config.num_cpus, include_dashboard=False, configure_logging=False, _node_ip_address="127.0.0.1")
                else:
                    ray.init(address=config.ray_address, configure_logging=False)
            except Exception as exc:  # Ray raises ConnectionError, RuntimeError or its own types here
                raise UnsPoseError(f"ray address {config.ray_address!r}: no Ray cluster answers there "
                                   f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'no detail'})") from exc
        resources = ray.cluster_resources()
        self.gpus = int(resources.get("GPU", 0))
        self.max_in_flight = config.max_in_flight or max(2, 2 * int(resources.get("CPU", 1)))

    def map(self, fn: Callable, args: Sequence[tuple], names: Sequence[str], *, desc: str,
            gpu: bool = False) -> Iterator[tuple[int, object]]:
        """As :meth:`LocalExecutor.map`, handed back as they finish. On a :class:`TaskError` the
        tasks still running are cancelled; what finished before was handed back (and cached)."""
        ray = self.ray
        remote = ray.remote(_call).options(num_gpus=1 if gpu and self.gpus else 0, max_retries=0)
        pending: dict = {}
        queue = list(enumerate(args))[::-1]
        try:
            while queue or pending:
                while queue and len(pending) < self.max_in_flight:
                    index, item = queue.pop()
                    pending[remote.remote(fn, item)] = index
                done, _ = ray.wait(list(pending), num_returns=1)
                index = pending.pop(done[0])
                ok, value = ray.get(done[0])
                if not ok and not isinstance(value, UnsPoseError):
                    raise TaskError(desc, names[index], value) from value
                yield index, value
        finally:
            # Not force=True: force-cancelling a task whose result is already on its way aborts the
            # driver in Ray 2.61 ("Check failed: ... Tried to complete task that was not pending",
            # task_manager.cc; seen once in CI). A plain cancel interrupts a running task instead.
            for ref in pending:
                ray.cancel(ref)


def _check_answers(address: str, timeout: float = 5.0) -> None:
    """Raise at once when nothing listens at ``HOST:PORT`` (Ray itself retries for minutes)."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise UnsPoseError(f"ray address {address!r}: expected auto or HOST:PORT")
    try:
        socket.create_connection((host.removeprefix("ray://"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise UnsPoseError(f"ray address {address!r}: no Ray cluster answers there ({exc.strerror or exc})") from exc


class TaskError(RuntimeError):
    """A task failed with something other than bad input (a bug, a worker lost): the run stops."""

    def __init__(self, desc: str, name: str, cause: BaseException):
        super().__init__(f"{desc}: {name} failed: {type(cause).__name__}: {cause}")
        self.name = name


def _call(fn: Callable, item: tuple) -> tuple[bool, object]:
    """Runs on a Ray worker: (True, result) or (False, the exception), so a task's error comes back as data."""
    try:
        return True, fn(*item)
    except Exception as exc:  # handed to the driver, which decides (bad input is skipped, a bug stops the run)
        return False, exc


def make_executor(config: ExecutorConfig = ExecutorConfig()) -> Executor:
    """The executor ``config`` names."""
    if config.executor == "local":
        return LocalExecutor()
    if config.executor == "ray":
        return RayExecutor(config)
    raise UnsPoseError(f"executor {config.executor!r}: expected local or ray")
