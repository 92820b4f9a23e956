"""The Ray executor (``--executor ray``, extra ``[cluster]``): a stage's work items on a Ray cluster.

One Ray actor per worker: an actor is one process, so ``init(*init_args)`` runs once in its
constructor (one GL context, one loaded shape space per worker process, as in the local spawn
pool) and the items go to the actors through :class:`ray.util.ActorPool`. The actors are
killed when :meth:`RayExecutor.map` ends (finished, failed or closed).

The jobs read their inputs and write their outputs themselves, at the paths in the items and
in ``init_args``: the nodes must share a filesystem, mounted at the same path.
:meth:`RayExecutor.check_shared` makes sure of it for an output folder before the first job
runs (every worker reads a token file this process wrote there).

The workers get this process's thread settings (``OPENBLAS_NUM_THREADS`` and the others of
:data:`FORWARDED_ENV`, as the local pool's spawned children inherit them) through a Ray
runtime environment holding only those variables; nothing else is shipped, so every node
needs augkit installed (``docs/cluster.md``).

An exception raised by a job is raised here as the same exception (same type, same message;
the worker's traceback is its ``__cause__``), so a stage's one-line error stays one line.
"""

from __future__ import annotations

import logging
import os
import pickle
import socket
import traceback
import uuid
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from augkit.errors import AugkitError, MissingDependencyError

__all__ = ["RayExecutor", "RayExecutorError", "FORWARDED_ENV"]

#: Environment variables the workers get from this process when it has them set: the thread
#: counts the stages and the CLI set (numpy's BLAS reads its count when numpy is imported, so
#: it must be in the environment the worker starts with), the GL backend choice and the data root.
FORWARDED_ENV = (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "LP_NUM_THREADS",
    "PYOPENGL_PLATFORM",
    "EGL_DEVICE_ID",
    "AUGKIT_DATA",
)

_TOKEN_PREFIX = ".augkit-ray-token-"


class RayExecutorError(AugkitError, RuntimeError):
    """The Ray cluster cannot run the stage (no shared filesystem, too few CPUs, a worker died)."""


class RemoteTraceback(Exception):
    """The traceback of an exception raised in a Ray worker (the ``__cause__`` of the re-raised one)."""

    def __init__(self, tb: str):
        super().__init__(tb)
        self.tb = tb

    def __str__(self) -> str:
        return self.tb


def _pack(exc: BaseException) -> tuple[BaseException, str]:
    """(an exception that pickles back to the same type and message, the worker's traceback)."""
    tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    try:
        back = pickle.loads(pickle.dumps(exc))
        if type(back) is not type(exc) or str(back) != str(exc):
            raise TypeError("does not round-trip")
        exc.__traceback__ = None  # the traceback travels as text
        return exc, tb
    except Exception:  # noqa: BLE001 -- an exception class that cannot be sent as it is
        return RuntimeError(f"{type(exc).__name__}: {exc}"), tb


class _Worker:
    """One worker process: checks the shared folders, runs ``init`` once, then the jobs."""

    def __init__(self, job, init, init_args, tokens):
        self.job = job
        self.failed = None
        try:
            for path, token in tokens:
                _check_token(path, token)
            if init is not None:
                init(*init_args)
        except BaseException as e:  # noqa: BLE001 -- reported by ready(), raised by the driver
            self.failed = _pack(e)

    def ready(self):
        return self.failed

    def run(self, item):
        try:
            return True, self.job(item)
        except Exception as e:  # noqa: BLE001 -- raised by the driver
            return False, _pack(e)


def _check_token(path: str, token: str) -> None:
    p = Path(path)
    try:
        seen = p.read_text()
    except OSError:
        seen = None
    if seen != token:
        raise RayExecutorError(
            f"{p.parent} is not visible from the Ray worker on {socket.gethostname()} (a file written there by the "
            "driver is missing): --executor ray needs the output folder on a filesystem every node mounts at the "
            "same path"
        )


def _write_token(folder: Path) -> tuple[str, str]:
    """A new token file in ``folder``: (its path, its text)."""
    tok = uuid.uuid4().hex
    path = folder / f"{_TOKEN_PREFIX}{tok}"
    path.write_text(tok)
    return str(path), tok


def _token_dir(path: Path) -> Path:
    """``path`` if it exists, else its nearest existing parent (where the token can go)."""
    p = Path(os.path.abspath(path))
    while not p.is_dir() and p != p.parent:
        p = p.parent
    return p


class RayExecutor:
    """``workers`` Ray actors (one process and one CPU each) on a Ray cluster.

    Parameters
    ----------
    workers : number of actors (>= 1); the cluster needs at least that many CPUs.
    address : the cluster to join (``ray://host:10001``, ``host:6379``, ``auto``); None starts a
        local Ray with ``num_cpus=workers`` in this process, or reuses the one already running.
    """

    def __init__(self, workers: int = 1, address: str | None = None):
        if int(workers) < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        try:
            import ray
        except ImportError:
            raise MissingDependencyError("--executor ray needs Ray: pip install 'augkit[cluster]'") from None
        self.workers = int(workers)
        self.address = address
        self._shared: list[Path] = []
        if not ray.is_initialized():
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report from a library
            kw = dict(
                include_dashboard=False,
                logging_level=logging.WARNING,
                log_to_driver=True,
                configure_logging=True,
                ignore_reinit_error=True,
            )
            try:
                if address is None:
                    ray.init(num_cpus=self.workers, **kw)
                else:
                    ray.init(address=address, **kw)
            except (ConnectionError, RuntimeError, ValueError) as e:
                first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                raise RayExecutorError(f"cannot start or join Ray at {address or 'a local Ray'}: {first}") from e
        cpus = ray.cluster_resources().get("CPU", 0)
        if cpus < self.workers:
            raise RayExecutorError(f"--workers {self.workers} but the Ray cluster has {cpus:g} CPUs")

    def check_shared(self, path) -> None:
        """From the next :meth:`map` on, before its first job, every worker must see ``path`` (a
        folder the jobs write, or a file in it): each worker reads a token file this process has
        just written there (then removed), or the map fails with a :class:`RayExecutorError`."""
        self._shared.append(Path(path))

    def map(
        self,
        job: Callable[[Any], Any],
        items: Iterable[Any],
        *,
        init: Callable[..., None] | None = None,
        init_args: tuple = (),
        ordered: bool = False,
    ) -> Iterator[Any]:
        import ray
        from ray.util import ActorPool

        items = list(items)
        if not items:
            return
        env = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ}
        opts: dict = dict(num_cpus=1, max_restarts=0, max_task_retries=0)
        if env:
            opts["runtime_env"] = {"env_vars": env}
        cls = ray.remote(_Worker).options(**opts)
        tokens = []
        actors = []
        try:
            for d in dict.fromkeys(_token_dir(p) for p in self._shared):
                tokens.append(_write_token(d))
            actors = [cls.remote(job, init, tuple(init_args), tokens) for _ in range(min(self.workers, len(items)))]
            for failed in _get(ray, [a.ready.remote() for a in actors], "starting"):
                if failed is not None:
                    _raise(*failed)
            for t, _ in tokens:
                Path(t).unlink(missing_ok=True)
            tokens = []
            pool = ActorPool(actors)
            it = (pool.map if ordered else pool.map_unordered)(lambda a, item: a.run.remote(item), items)
            while True:
                try:
                    ok, value = next(it)
                except StopIteration:
                    return
                except ray.exceptions.RayError as e:
                    raise _ray_error(e, "running a job") from e
                if not ok:
                    _raise(*value)
                yield value
        finally:
            for t, _ in tokens:
                Path(t).unlink(missing_ok=True)
            for a in actors:
                ray.kill(a, no_restart=True)


def _get(ray, refs, what: str):
    try:
        return ray.get(refs)
    except ray.exceptions.RayError as e:
        raise _ray_error(e, what) from e


def _ray_error(e: BaseException, what: str) -> RayExecutorError:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return RayExecutorError(f"a Ray worker failed {what}: {type(e).__name__}: {lines[0] if lines else ''}")


def _raise(exc: BaseException, tb: str):
    raise exc from RemoteTraceback(tb)
