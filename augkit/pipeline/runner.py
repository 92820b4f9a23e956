r"""The stage runner: what annotate-shapes, extract-meshes and render share.

A stage gives the runner its work items (frames) that are not done yet and a **job**: a
module-level function (it travels to the workers by reference) that computes one item, writes
its outputs atomically and returns a list of :class:`Done`, one per record it made. The runner
owns the rest:

* **the settings file** (:func:`open_settings`): what a stage's outputs depend on besides their
  inputs, one JSON object (``indent=1``, keys sorted); a run into an output made with other
  settings is refused with one message naming the keys (:func:`settings_mismatch`), or, where the
  stage allows it (build-dataset's render), starts over;
* **the resume journal**: a :class:`Done` with a ``text`` is journaled in the parent process
  after the item's outputs are complete, so a kill at any moment leaves only complete items in
  it. Two layouts: :class:`LineJournal` (one JSON line per record appended to one file,
  ``SHAPES.jsonl.partial``) and :class:`FileJournal` (one file per record, ``OUT/.render/`` and
  ``MESHLIB/.work/``); a stage reads its journal back on the next start and skips what it holds;
* **temporaries** of a killed run (:func:`clean_temporaries`);
* **thread settings** (:func:`worker_threads`, :func:`set_threads`): every worker process gets
  ``cpu_count // workers`` threads for OpenCV and llvmpipe and one for BLAS;
* **the shard** (``--shard K/N``, :func:`parse_shard`, :func:`shard_frames`);
* **the executor** (:mod:`augkit.pipeline.executors`) and **the progress bar**
  (:func:`run_items`). With one local worker the items run in this process, optionally with
  the next item read ahead on a thread and the previous item's files written on another
  (:class:`Overlap`, render's reader / writer pipeline).

Outputs do not depend on the executor, the number of workers, the shard or a resume: a job's
randomness is seeded per item, and whatever is written in a shared order (SHAPES.jsonl, the
index, the manifest) is written by the stage from the journal, in item order.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from augkit.errors import AugkitError, OptionError
from augkit.io import atomic_write_text
from augkit.pipeline.executors import LocalExecutor

__all__ = [
    "Done",
    "Overlap",
    "LineJournal",
    "FileJournal",
    "open_settings",
    "check_settings",
    "settings_mismatch",
    "settings_text",
    "clean_temporaries",
    "worker_threads",
    "set_threads",
    "parse_shard",
    "shard_frames",
    "run_items",
    "CRASH_AFTER_ENV",
]

#: Test hook: with ``AUGKIT_TEST_CRASH_AFTER=N`` the process running the items is killed
#: (``SIGKILL``, no clean-up) right after the N-th record of this run is journaled. The resume
#: tests use it to stop a real run at a known point; unset, it costs one dict lookup per run.
CRASH_AFTER_ENV = "AUGKIT_TEST_CRASH_AFTER"


# -- results -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Done:
    """One record a job made.

    key : the record's name in the journal (``000004``, ``000004_2``).
    text : what the journal holds for it (a JSON line); None journals nothing (a record that
        failed and is to be retried next time).
    value : what the stage collects in the parent (the record, an error, ...).
    """

    key: str
    text: str | None
    value: Any = None


@dataclass(frozen=True)
class Overlap:
    """The in-process pipeline of a stage (one local worker): ``prepare(item)`` runs on a reader
    thread one item ahead; ``run(item, prepared, writer)`` (``prepared``: a future of
    ``prepare``'s result) computes the item, submits its file writes to ``writer`` (a one-thread
    executor) and returns ``(written, finish)``: the future of those writes and a function
    giving the item's :class:`Done` list once they are done (the writes may complete the
    record). The runner journals an item's records only then, and keeps one write in flight."""

    prepare: Callable[[Any], Any]
    run: Callable[[Any, Any, Any], tuple[Any, Callable[[], list[Done]]]]


# -- journals ------------------------------------------------------------------------------


class LineJournal:
    """One file, one JSON line per record, appended (``SHAPES.jsonl.partial``).

    :meth:`start` rewrites it with the complete lines kept from earlier runs (a kill mid-line
    leaves a partial last line, which the stage's reader drops); :meth:`add` appends with one
    ``write`` per whole line, so a kill never leaves half a record behind a complete one.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._fd: int | None = None
        self.added = 0

    def start(self, kept_text: str | None = None) -> None:
        """Open for appending, after writing ``kept_text`` (None: the stage wrote the kept
        lines itself, atomically)."""
        if kept_text is not None:
            from augkit.io import atomic_write_text

            atomic_write_text(self.path, kept_text)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)

    def add(self, key: str, text: str) -> None:
        os.write(self._fd, text.encode("utf-8"))
        self.added += 1

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def is_empty(self) -> bool:
        return not self.path.is_file() or self.path.stat().st_size == 0

    def remove(self) -> None:
        self.close()
        self.path.unlink(missing_ok=True)


class FileJournal:
    """One file ``DIR/<key>.json`` per record, written atomically (``OUT/.render/``,
    ``MESHLIB/.work/``): an item is done when its file exists."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.added = 0

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.json"

    def has(self, key: str) -> bool:
        return self.path(key).is_file()

    def read(self, key: str):
        """The record's JSON, or None when it is missing or unreadable (then it is redone)."""
        try:
            return json.loads(self.path(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def keys(self) -> list[str]:
        return sorted(p.stem for p in self.folder.glob("[!.]*.json"))

    def add(self, key: str, text: str) -> None:
        atomic_write_text(self.path(key), text)
        self.added += 1

    def remove(self, key: str) -> None:
        self.path(key).unlink(missing_ok=True)

    def close(self) -> None:
        pass


# -- the settings file ---------------------------------------------------------------------


def settings_text(settings: dict) -> str:
    """The bytes of a settings file: one JSON object, ``indent=1``, keys sorted."""
    return json.dumps(settings, indent=1, sort_keys=True) + "\n"


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def settings_mismatch(path: Path, theirs: dict, mine: dict) -> str | None:
    """The one message for a resume with other settings (None when they are equal): every key
    that differs (nested keys dotted: ``config.num_cars``), first six shown."""
    a, b = _flat(theirs), _flat(mine)
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if not diff:
        return None
    shown = ", ".join(f"{k} was {a.get(k)!r}, now {b.get(k)!r}" for k in diff[:6])
    more = f" and {len(diff) - 6} more" if len(diff) > 6 else ""
    return (
        f"{path}: the outputs beside it were made with other settings ({shown}{more}); "
        "use another --out or the same settings"
    )


def check_settings(path: str | os.PathLike, mine: dict, *, error: type[AugkitError] = AugkitError) -> None:
    """Raise ``error`` when the settings recorded in ``path`` are missing, unreadable or differ
    from ``mine`` (the message names the keys)."""
    path = Path(path)
    try:
        theirs = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(
            f"{path}: missing, so the outputs beside it have unknown settings; "
            "use another --out (or delete the old outputs)"
        ) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error(f"{path}: not a settings file ({e})") from None
    if not isinstance(theirs, dict):
        raise error(f"{path}: not a settings file (a JSON {type(theirs).__name__})")
    msg = settings_mismatch(path, theirs, mine)
    if msg:
        raise error(msg)


def open_settings(
    path: str | os.PathLike,
    mine: dict,
    *,
    prior: bool,
    error: type[AugkitError] = AugkitError,
    on_change: Callable[[], None] | None = None,
) -> bool:
    """Check and write a stage's settings file before its first item runs.

    prior : the output holds results of an earlier run (their settings must be ``mine``).
    on_change : called instead of raising when they differ (the stage starts over).

    Returns True when the file was written by this call (it did not exist before).
    """
    path = Path(path)
    if prior:
        try:
            check_settings(path, mine, error=error)
            return False
        except AugkitError:
            if on_change is None:
                raise
            on_change()
    existed = path.is_file()
    atomic_write_text(path, settings_text(mine))
    return not existed


def clean_temporaries(folders: Iterable[str | os.PathLike]) -> int:
    """Remove the temporary files a killed run left in ``folders`` (``.NAME.XXXX.tmp.EXT`` of
    :func:`augkit.io.atomic_path`); returns how many."""
    n = 0
    for d in map(Path, folders):
        if d.is_dir():
            for p in d.glob(".*.tmp*"):
                p.unlink(missing_ok=True)
                n += 1
    return n


# -- threads -------------------------------------------------------------------------------


def worker_threads(workers: int) -> int:
    """Threads each of ``workers`` processes may use: ``cpu_count // workers`` (at least 1)."""
    return max(1, (os.cpu_count() or 1) // max(1, int(workers)))


def set_threads(threads: int) -> None:
    """In a worker process: llvmpipe (``LP_NUM_THREADS``) and OpenCV use ``threads`` threads,
    BLAS one. llvmpipe and OpenCV each start a thread per core, and numpy's BLAS one per core
    for every small product: with one worker per core that is oversubscription. The user's own
    environment settings win."""
    os.environ.setdefault("LP_NUM_THREADS", str(threads))
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(int(threads))


def _init_worker(threads: int, init: Callable[..., None] | None, init_args: tuple) -> None:
    set_threads(threads)
    if init is not None:
        init(*init_args)


# -- shards --------------------------------------------------------------------------------


def parse_shard(spec: str | None) -> tuple[int, int]:
    """``--shard K/N`` (1 <= K <= N) -> ``(K, N)``; None -> ``(1, 1)``."""
    if spec is None:
        return 1, 1
    parts = str(spec).split("/")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise OptionError(f"--shard must be K/N with whole numbers 1 <= K <= N, got {spec!r}")
    k, n = int(parts[0]), int(parts[1])
    if not 1 <= k <= n:
        raise OptionError(f"--shard {spec}: need 1 <= K <= N (shard K of N), got K = {k}, N = {n}")
    return k, n


def shard_frames(frames: Iterable[str], k: int, n: int) -> list[str]:
    """Frames of shard ``k`` of ``n``: every n-th of the sorted list, starting at the k-th."""
    return sorted(frames)[k - 1 :: n]


# -- running the items ---------------------------------------------------------------------


def _in_process(executor, n_items: int) -> bool:
    return isinstance(executor, LocalExecutor) and (executor.workers == 1 or n_items <= 1)


def run_items(
    job: Callable[[Any], list[Done]],
    items: list,
    *,
    journal,
    executor=None,
    init: Callable[..., None] | None = None,
    init_args: tuple = (),
    local_init_args: tuple | None = None,
    on_done: Callable[[Done], None] | None = None,
    overlap: Overlap | None = None,
    ordered: bool = False,
    desc: str,
    unit: str = "frame",
    total: int | None = None,
    initial: int = 0,
    progress: bool = True,
    shared: str | os.PathLike | Iterable | None = None,
) -> None:
    """Run ``job`` over ``items`` on ``executor`` and journal every record as it arrives.

    Parameters
    ----------
    job : module-level ``job(item) -> [Done, ...]``; it writes the item's outputs (atomically)
        before it returns.
    items : the work items still to do.
    journal : :class:`LineJournal` (started) or :class:`FileJournal`; each :class:`Done` with a
        ``text`` is added to it here, in this process.
    executor : :mod:`augkit.pipeline.executors` executor (default: one local worker).
    init, init_args : per-worker state (``init(*init_args)`` once in every worker process, after
        :func:`set_threads`); ``local_init_args`` replaces ``init_args`` when the items run in
        this process (objects already loaded need not be loaded again).
    on_done : called in this process with every :class:`Done`, after it is journaled.
    overlap : :class:`Overlap` used when the items run in this process.
    ordered : results in item order (else as they finish; the outputs are the same).
    desc, unit, total, initial : the progress bar (``total``: records of the whole stage,
        ``initial``: those done before; one step per :class:`Done`).
    shared : the folder(s) the jobs write; an executor whose workers run elsewhere checks that
        they see them (``Executor.check_shared``) before the first job.
    """
    from tqdm import tqdm

    executor = executor or LocalExecutor(1)
    items = list(items)
    crash_after = int(os.environ.get(CRASH_AFTER_ENV) or 0)
    bar = tqdm(total=total, initial=initial, unit=unit, desc=desc, disable=not progress, dynamic_ncols=True)

    def take(dones: list[Done]) -> None:
        for d in dones:
            if d.text is not None:
                journal.add(d.key, d.text)
                if crash_after and journal.added >= crash_after:
                    import signal

                    os.kill(os.getpid(), signal.SIGKILL)
            if on_done is not None:
                on_done(d)
            bar.update(1)

    try:
        if _in_process(executor, len(items)):
            if init is not None:
                init(*(init_args if local_init_args is None else local_init_args))
            if overlap is None or not items:
                for it in items:
                    take(job(it))
            else:
                _run_overlapped(overlap, items, take)
        else:
            # Spawned children read this when they import numpy (before the init runs).
            os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
            threads = worker_threads(executor.workers)
            if shared is not None and hasattr(executor, "check_shared"):
                for path in [shared] if isinstance(shared, (str, os.PathLike)) else shared:
                    executor.check_shared(path)
            for dones in executor.map(
                job, items, init=_init_worker, init_args=(threads, init, init_args), ordered=ordered
            ):
                take(dones)
    finally:
        bar.close()


def _run_overlapped(overlap: Overlap, items: list, take: Callable[[list[Done]], None]) -> None:
    """Item i is computed while item i + 1 is read (reader thread) and item i - 1's files are
    written (writer thread); records are journaled once their item's writes are done."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as writer, ThreadPoolExecutor(1) as reader:
        pending: list = []
        ahead = reader.submit(overlap.prepare, items[0])
        for i, it in enumerate(items):
            cur = ahead
            ahead = reader.submit(overlap.prepare, items[i + 1]) if i + 1 < len(items) else None
            pending.append(overlap.run(it, cur, writer))
            while len(pending) > 1 or (pending and pending[0][0].done()):
                fut, finish = pending.pop(0)
                fut.result()
                take(finish())
        for fut, finish in pending:
            fut.result()
            take(finish())
