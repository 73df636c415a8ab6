"""Where the dataset factory's per-sample jobs run: in this process, in K local processes, or as Ray tasks.

Every backend runs the same function on the same picklable jobs and hands each result back to the caller as
soon as it is done, so the caller can record finished samples one by one (and a crash loses at most the
samples in flight). The order in which results arrive does not matter: a sample's seed and output path are
fixed by its index before it is submitted.

Local processes use the ``spawn`` start method (Mitsuba and Dr.Jit are not fork-safe) and each renders whole
samples with ``cores // K`` renderer threads, so K workers never oversubscribe the machine. Ray is optional:
``--backend ray`` joins an existing cluster (``ray start`` on the nodes, ``--address`` to join) and each task
asks the scheduler for as many CPUs as it runs threads.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from phantom.common.config import UserError

log = logging.getLogger("veinstereo.dataset")

J = TypeVar("J")
BACKENDS = ("local", "ray")


class BackendError(UserError, RuntimeError):
    """A backend that cannot run here (Ray missing, cluster unreachable, bad worker count)."""


def available_cores() -> int:
    """CPU cores this process may use (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS and Windows have no affinity mask
        return max(1, os.cpu_count() or 1)


def threads_per_worker(workers: int, cores: int | None = None) -> int:
    """Renderer threads each of ``workers`` processes gets so that together they use the cores once.

    Args:
        workers: number of worker processes (>= 1).
        cores: cores to share; defaults to :func:`available_cores`.

    Returns:
        ``max(1, cores // workers)``.
    """
    if workers < 1:
        raise BackendError(f"--workers {workers} is out of range; allowed: >= 1")
    return max(1, (cores or available_cores()) // workers)


def die_with_parent() -> None:
    """Ask Linux to SIGKILL this worker when the process that started it dies (a ``kill -9`` of the run).

    Otherwise an orphaned worker finishes its sample and renames it into place while the resumed run renders
    the same sample again. A no-op where ``prctl`` does not exist.
    """
    with contextlib.suppress(OSError, AttributeError):  # pragma: no cover - no prctl (not Linux): a no-op
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL)
        parent = multiprocessing.parent_process()
        if parent is not None and os.getppid() != parent.pid:  # the parent died before prctl took effect
            os._exit(1)


def run_local(fn: Callable[[J], Any], jobs: Sequence[J], workers: int) -> Iterator[Any]:
    """Run ``fn(job)`` for every job, yielding each result as soon as it is done.

    With ``workers == 1`` the jobs run one after another in this process (no start-up cost); otherwise in a
    ``ProcessPoolExecutor`` of ``workers`` spawned processes. The first exception stops the run: jobs not yet
    started are cancelled, running ones are waited for (their results are still yielded first, so finished
    work is recorded), then the exception is raised.
    """
    if workers < 1:
        raise BackendError(f"--workers {workers} is out of range; allowed: >= 1")
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            yield fn(job)
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)), mp_context=context, initializer=die_with_parent
    ) as pool:
        pending: set[Future] = {pool.submit(fn, job) for job in jobs}
        error: BaseException | None = None
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    if future.cancelled():
                        continue
                    exc = future.exception()
                    if exc is None:
                        yield future.result()
                    elif error is None:
                        error = exc
                        for other in pending:
                            other.cancel()
        finally:
            for other in pending:
                other.cancel()
        if error is not None:
            raise error


def import_ray() -> Any:
    """Import Ray or raise a one-line :class:`BackendError` that says how to install it."""
    try:
        import ray
    except ImportError:
        raise BackendError(
            "--backend ray needs Ray, which is not installed; install it with: pip install -e '.[cluster]'"
            " (or pip install ray)"
        ) from None
    return ray


def run_ray(fn: Callable[[J], Any], jobs: Sequence[J], *, threads: int, address: str | None = None) -> Iterator[Any]:
    """Run ``fn(job)`` for every job as a Ray task, yielding each result as soon as it is done.

    Args:
        fn: an importable module-level function (workers import it by name).
        jobs: picklable job descriptions; their output paths must be on storage every node shares.
        threads: renderer threads per task; each task reserves that many CPUs from the scheduler.
        address: the cluster to join (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``). ``None`` joins the
            instance this process already initialised, or starts a local one.

    The first failed task stops the run: tasks not yet finished are cancelled and the error is raised.
    """
    ray = import_ray()
    if not ray.is_initialized():
        try:
            ray.init(address=address, log_to_driver=False, include_dashboard=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise BackendError(f"--address {address}: cannot join the Ray cluster ({exc})") from None
    task = ray.remote(num_cpus=threads, max_retries=0)(fn)
    refs = [task.remote(job) for job in jobs]
    remaining = list(refs)
    try:
        while remaining:
            done, remaining = ray.wait(remaining, num_returns=1)
            for ref in done:
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    # the task's own exception (a UserError, a full disk) so the command prints its one line
                    cause = getattr(exc, "cause", None)
                    raise (cause if isinstance(cause, BaseException) else exc) from None
                yield result
    finally:
        for ref in remaining:
            ray.cancel(ref, force=False)


def run_jobs(
    fn: Callable[[J], Any],
    jobs: Sequence[J],
    *,
    backend: str = "local",
    workers: int = 1,
    threads: int = 1,
    address: str | None = None,
) -> Iterator[Any]:
    """Run the jobs on the chosen backend (``local`` or ``ray``), yielding results as they finish."""
    if backend == "local":
        return run_local(fn, jobs, workers)
    if backend == "ray":
        return run_ray(fn, jobs, threads=threads, address=address)
    raise BackendError(f"--backend {backend!r} is not known; allowed: {', '.join(BACKENDS)}")


__all__ = [
    "BACKENDS",
    "BackendError",
    "available_cores",
    "die_with_parent",
    "import_ray",
    "run_jobs",
    "run_local",
    "run_ray",
    "threads_per_worker",
]
