"""Running many independent jobs: in this process, over local cores, or on a Ray cluster.

Campaigns (fuzzing, mutation analysis) hand a picklable function and a list of inputs to an
executor and get the results back in input order, with a progress callback per result.
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Protocol, TypeVar

from medvla_safety.errors import MissingDependencyError

__all__ = ["Executor", "LocalExecutor", "RayExecutor", "SerialExecutor", "make_executor"]

T = TypeVar("T")
R = TypeVar("R")
Progress = Callable[[int, int], None]


class Executor(Protocol):
    """Maps a function over inputs; results come back in input order."""

    def map(
        self, fn: Callable[[Any], Any], items: Sequence[Any], progress: Progress | None = None
    ) -> list[Any]:
        """``[fn(x) for x in items]``, possibly in parallel."""
        ...


class SerialExecutor:
    """Everything in this process (for debugging and small campaigns)."""

    def map(
        self, fn: Callable[[Any], Any], items: Sequence[Any], progress: Progress | None = None
    ) -> list[Any]:
        """Run ``fn`` on each item in turn."""
        out = []
        for i, x in enumerate(items):
            out.append(fn(x))
            if progress:
                progress(i + 1, len(items))
        return out


class LocalExecutor:
    """Worker processes on this machine.

    Args:
        jobs: Number of processes (default: the CPU count).
    """

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = max(1, jobs or os.cpu_count() or 1)
        self._pool: ProcessPoolExecutor | None = None

    def start(self, preload: Sequence[str] = ()) -> None:
        """Start the worker processes now, each importing the modules ``preload`` names.

        Their start-up (a fresh interpreter and its imports) then overlaps the caller's own
        work before :meth:`map`; the next :meth:`map` runs on them and stops them after.
        """
        if self.jobs == 1 or self._pool is not None:
            return
        self._pool = self._new_pool(self.jobs)
        # a process is spawned per task while none is idle: one task each starts them all
        for _ in range(self.jobs):
            self._pool.submit(_preload, tuple(preload))

    def close(self) -> None:
        """Stop workers :meth:`start` started that no :meth:`map` has used (a no-op otherwise)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(cancel_futures=True)

    @staticmethod
    def _new_pool(workers: int) -> ProcessPoolExecutor:
        # spawn, not fork: a forked child inherits OpenGL contexts, solver threads and locks
        # of the parent (a parent that has rendered hangs its forked workers)
        context = multiprocessing.get_context("spawn")
        return ProcessPoolExecutor(max_workers=workers, mp_context=context)

    def map(
        self, fn: Callable[[Any], Any], items: Sequence[Any], progress: Progress | None = None
    ) -> list[Any]:
        """Run ``fn`` over ``items`` in ``jobs`` processes."""
        started, self._pool = self._pool, None
        if self.jobs == 1 or len(items) <= 1:
            if started is not None:
                started.shutdown(cancel_futures=True)
            return SerialExecutor().map(fn, items, progress)
        results: list[Any] = [None] * len(items)
        with started or self._new_pool(min(self.jobs, len(items))) as pool:
            futures = {pool.submit(fn, x): i for i, x in enumerate(items)}
            for done, fut in enumerate(as_completed(futures), start=1):
                results[futures[fut]] = fut.result()
                if progress:
                    progress(done, len(items))
        return results


def _preload(modules: tuple[str, ...]) -> None:
    """Import ``modules`` in a worker process (its start-up work, done before the first task)."""
    for name in modules:
        importlib.import_module(name)


class RayExecutor:
    """Tasks on a Ray cluster.

    Args:
        address: ``"auto"``, ``"ray://host:10001"``, or None for a local Ray started on demand.
        num_cpus: CPUs for a Ray started here.
    """

    def __init__(self, address: str | None = None, *, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise MissingDependencyError("the Ray executor", "ray", "ray") from None
        os.environ.setdefault("RAY_AUTH_MODE", "disabled")
        self._ray = ray
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {
                "ignore_reinit_error": True,
                "log_to_driver": False,
                "include_dashboard": False,
            }
            if address:
                kwargs["address"] = address
            elif num_cpus:
                kwargs["num_cpus"] = num_cpus
            ray.init(**kwargs)

    def map(
        self, fn: Callable[[Any], Any], items: Sequence[Any], progress: Progress | None = None
    ) -> list[Any]:
        """Run ``fn`` over ``items`` as Ray tasks."""
        ray = self._ray
        remote = ray.remote(fn)
        refs = [remote.remote(x) for x in items]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(items)
        pending = list(refs)
        done_count = 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                results[index[ref]] = ray.get(ref)
                done_count += 1
                if progress:
                    progress(done_count, len(items))
        return results


def make_executor(
    kind: str = "local", *, jobs: int | None = None, address: str | None = None
) -> Executor:
    """An executor by name: ``serial``, ``local`` (processes) or ``ray``.

    Example:
        >>> make_executor("serial").map(abs, [-1, 2])
        [1, 2]
    """
    if kind == "serial":
        return SerialExecutor()
    if kind == "local":
        return LocalExecutor(jobs)
    if kind == "ray":
        return RayExecutor(address, num_cpus=jobs)
    raise ValueError(f"unknown executor {kind!r}; use serial, local or ray")
