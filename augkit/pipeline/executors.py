"""Executors: where the work items of a stage run.

Every executor has one method, :meth:`Executor.map`, with the same contract:

* ``job`` and ``init`` are module-level functions (they travel by reference, as pickles do);
* ``init(*init_args)`` runs once in every worker process before its first job (it opens the GL
  context, loads the shape space, sets thread counts); with one worker it runs in this process;
* ``job(item)`` returns a picklable result; :meth:`map` yields the results in item order when
  ``ordered`` and as they finish otherwise. An exception in a job is raised here.

Outputs never depend on the executor or the number of workers: a stage's randomness is seeded
per item, and whatever is written in a shared order is written by the runner in item order.

``local`` (:class:`LocalExecutor`) is a pool of ``spawn``-ed processes (a fork after a GL context
exists hangs); ``ray`` (:mod:`augkit.pipeline.ray_executor`, extra ``[cluster]``) runs the items
as tasks on a Ray cluster whose nodes share a filesystem.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

__all__ = ["Executor", "LocalExecutor", "make_executor", "EXECUTORS"]

#: Names accepted by ``--executor``.
EXECUTORS = ("local", "ray")


class Executor(Protocol):
    """Runs ``job`` over work items on ``workers`` processes."""

    workers: int

    def map(
        self,
        job: Callable[[Any], Any],
        items: Iterable[Any],
        *,
        init: Callable[..., None] | None = None,
        init_args: tuple = (),
        ordered: bool = False,
    ) -> Iterator[Any]: ...

    def check_shared(self, path) -> None:
        """Make sure the workers of the next :meth:`map` see the folder ``path`` (written by the jobs)."""
        ...


class LocalExecutor:
    """``workers`` spawned processes on this machine; 1 runs every job in this process.

    Parameters
    ----------
    workers : number of processes (>= 1).
    """

    def __init__(self, workers: int = 1):
        if int(workers) < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = int(workers)

    def check_shared(self, path) -> None:
        """Nothing to check: every worker runs on this machine."""

    def map(self, job, items, *, init=None, init_args=(), ordered=False):
        items = list(items)
        if self.workers == 1 or len(items) <= 1:
            if init is not None:
                init(*init_args)
            for it in items:
                yield job(it)
            return
        ctx = mp.get_context("spawn")  # forking a process that holds a GL context hangs
        with ctx.Pool(min(self.workers, len(items)), initializer=init, initargs=init_args) as pool:
            yield from (pool.imap if ordered else pool.imap_unordered)(job, items)


def make_executor(kind: str = "local", workers: int = 1, *, address: str | None = None) -> Executor:
    """The executor named by ``--executor`` (``local`` or ``ray``)."""
    if kind == "local":
        if address is not None:
            raise ValueError("--ray-address needs --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        from augkit.pipeline.ray_executor import RayExecutor  # extra [cluster]

        return RayExecutor(workers, address=address)
    raise ValueError(f"unknown executor {kind!r}: expected one of {', '.join(EXECUTORS)}")
