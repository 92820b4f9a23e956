"""Atomic file output: a reader never sees a half-written file, a crash leaves none behind."""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from pathlib import Path


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path`` (same suffix); on success it replaces ``path``.

    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp makes the file private (0600); give it the mode a plain open() would.
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def check_writable(path: str | os.PathLike) -> None:
    """Raise the OSError that writing below ``path`` would raise, before any work is done.

    A command whose output folder (or file's folder) cannot be written should say so at once,
    not after seconds of imports and fitting. ``path``'s nearest existing ancestor must be a
    folder in which a probe folder can be made (it is removed at once; nothing stays, and no
    missing folder is created). Callers that must not touch some tree (render's input root)
    check that first.
    """
    p = Path(path).absolute()
    anc = p
    while not anc.exists() and anc.parent != anc:
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        if anc != p:
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(anc))
        anc = p.parent  # an existing file is replaced atomically beside itself
    try:
        probe = tempfile.mkdtemp(prefix=".augkit-probe.", dir=anc)
    except OSError as e:
        # Name the path the user gave (the probe is ours), with the folder's own error.
        raise type(e)(e.errno, e.strerror, str(p)) from None
    os.rmdir(probe)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8, ``\\n`` newlines) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sha256_16(path: str | os.PathLike) -> str:
    """First 16 hex digits of the SHA-256 of a file: the ``space_sha256`` that ties a
    SHAPES.jsonl / MESHLIB record to its shape-space file (docs/pipeline_formats.md)."""
    return sha256_file(path)[:16]


def save_npz(path: str | os.PathLike, arrays: dict, *, compress: bool = True) -> None:
    """Write arrays as an ``.npz`` atomically, **byte-reproducibly**.

    ``np.savez`` stamps each zip member with the current time, so the same arrays give
    different bytes; here every member gets the fixed 1980-01-01 timestamp and members are
    written in the given order. Loads with ``np.load(path, allow_pickle=False)``.
    """
    import io
    import zipfile

    import numpy as np

    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=method) as zf:
            for name, value in arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = method
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())
