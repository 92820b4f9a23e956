"""KITTI ``label_2`` files: 15 columns (ground truth) or 16 (predictions, with a score).

Columns: ``type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]``.
Box geometry follows :mod:`augkit.geometry.conventions`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from augkit.errors import KittiFormatError
from augkit.io import atomic_write_text
from augkit.kitti._text import parse_finite, read_ascii

#: Object types of the KITTI object benchmark.
KITTI_TYPES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare")

_COLUMNS = (
    "type",
    "truncated",
    "occluded",
    "alpha",
    "x1",
    "y1",
    "x2",
    "y2",
    "h",
    "w",
    "l",
    "x",
    "y",
    "z",
    "rotation_y",
    "score",
)


@dataclass(frozen=True, eq=False)
class Labels:
    """The objects of one label file, as arrays (N objects).

    ``type`` (N,) str; ``truncated`` (N,) float in [0, 1] (-1 for DontCare); ``occluded``
    (N,) int in {0, 1, 2, 3} (-1 for DontCare); ``alpha`` (N,) radians; ``bbox`` (N, 4)
    ``x1 y1 x2 y2`` pixels; ``dims_hwl`` (N, 3) metres; ``location`` (N, 3) bottom centre in
    the rectified camera frame; ``rotation_y`` (N,); ``score`` (N,) or None (ground truth).
    """

    type: np.ndarray
    truncated: np.ndarray
    occluded: np.ndarray
    alpha: np.ndarray
    bbox: np.ndarray
    dims_hwl: np.ndarray
    location: np.ndarray
    rotation_y: np.ndarray
    score: np.ndarray | None = None
    source: str | None = field(default=None, compare=False)

    def __len__(self) -> int:
        return len(self.type)

    @property
    def boxes(self) -> np.ndarray:
        """(N, 7) ``(x, y, z, h, w, l, ry)`` boxes for :mod:`augkit.geometry`."""
        return np.concatenate([self.location, self.dims_hwl, self.rotation_y[:, None]], 1)

    def select(self, mask) -> "Labels":
        """The objects where ``mask`` (bool or index array) selects."""
        return Labels(
            self.type[mask],
            self.truncated[mask],
            self.occluded[mask],
            self.alpha[mask],
            self.bbox[mask],
            self.dims_hwl[mask],
            self.location[mask],
            self.rotation_y[mask],
            None if self.score is None else self.score[mask],
            self.source,
        )

    @staticmethod
    def empty(with_score: bool = False) -> "Labels":
        z = np.zeros(0)
        return Labels(
            np.zeros(0, dtype="<U16"),
            z,
            np.zeros(0, dtype=np.int64),
            z,
            np.zeros((0, 4)),
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            z,
            z.copy() if with_score else None,
        )

    @staticmethod
    def concatenate(parts: list["Labels"]) -> "Labels":
        if not parts:
            return Labels.empty()
        scored = {p.score is not None for p in parts}
        if len(scored) != 1:
            raise ValueError("cannot concatenate labels with and without scores")
        cat = lambda n: np.concatenate([getattr(p, n) for p in parts])  # noqa: E731
        return Labels(
            cat("type"),
            cat("truncated"),
            cat("occluded"),
            cat("alpha"),
            cat("bbox"),
            cat("dims_hwl"),
            cat("location"),
            cat("rotation_y"),
            cat("score") if scored == {True} else None,
        )


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def parse_labels(text: str, path: str | os.PathLike | None = None, *, with_score: bool | None = None) -> Labels:
    """Parse the text of a label file strictly.

    Parameters
    ----------
    text : the file's content.
    path : named in error messages.
    with_score : True demands 16 columns on every line (predictions), False demands 15,
        None accepts either but not a mix.

    Raises
    ------
    KittiFormatError : ``path:line: ...`` for a wrong column count, an object type not in
        :data:`KITTI_TYPES` (case matters), a non-number, NaN or infinity, an unknown occlusion
        code, negative dimensions, an inverted 2D box.
    """
    rows = []
    ncols_seen = None
    for lineno, line in enumerate(text.split("\n"), 1):
        if not line.strip():
            continue
        toks = line.split()
        n = len(toks)
        expected = {True: (16,), False: (15,), None: (15, 16)}[with_score]
        if n not in expected:
            want = " or ".join(str(e) for e in expected)
            hint = " (a prediction needs a score as 16th column)" if with_score and n == 15 else ""
            raise KittiFormatError(path, f"expected {want} columns, got {n}{hint}", lineno)
        if ncols_seen is None:
            ncols_seen = n
        elif n != ncols_seen:
            raise KittiFormatError(path, f"expected {ncols_seen} columns like the lines before, got {n}", lineno)
        typ = toks[0]
        if typ not in KITTI_TYPES:
            # The devkit compares types case-insensitively and skips unknown ones, so a typo
            # ("Cars") silently scores 0: refuse it here.
            near = [t for t in KITTI_TYPES if t.lower() == typ.lower()]
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            what = "number " if _is_number(typ) else ""
            raise KittiFormatError(
                path,
                f"column 'type': expected an object type ({', '.join(KITTI_TYPES)}), got {what}{typ!r}{hint}",
                lineno,
            )
        vals = [parse_finite(t, path, lineno, f"column '{_COLUMNS[i + 1]}'") for i, t in enumerate(toks[1:])]
        occ = vals[1]
        if occ != int(occ) or int(occ) not in (-1, 0, 1, 2, 3):
            raise KittiFormatError(path, f"column 'occluded': expected -1, 0, 1, 2 or 3, got {toks[2]!r}", lineno)
        if typ != "DontCare":
            # Predictions (and DontCare) carry -1 for "unknown".
            if not (0.0 <= vals[0] <= 1.0 or vals[0] == -1.0):
                raise KittiFormatError(
                    path, f"column 'truncated': expected a value in [0, 1] or -1, got {toks[1]!r}", lineno
                )
            if min(vals[7:10]) < 0 and vals[7:10] != [-1.0, -1.0, -1.0]:
                raise KittiFormatError(path, f"dimensions h w l must be >= 0, got {' '.join(toks[8:11])}", lineno)
        if vals[5] < vals[3] or vals[6] < vals[4]:
            raise KittiFormatError(path, f"2D box must have x1 <= x2 and y1 <= y2, got {' '.join(toks[4:8])}", lineno)
        rows.append((typ, vals))
    if not rows:
        return Labels.empty(with_score=bool(with_score))
    a = np.array([v for _, v in rows], dtype=np.float64)
    score = a[:, 14].copy() if a.shape[1] == 15 else None
    return Labels(
        type=np.array([t for t, _ in rows]),
        truncated=a[:, 0].copy(),
        occluded=a[:, 1].astype(np.int64),
        alpha=a[:, 2].copy(),
        bbox=a[:, 3:7].copy(),
        dims_hwl=a[:, 7:10].copy(),
        location=a[:, 10:13].copy(),
        rotation_y=a[:, 13].copy(),
        score=score,
        source=None if path is None else os.fspath(path),
    )


def read_label(path: str | os.PathLike, *, with_score: bool | None = None) -> Labels:
    """Read a ``label_2`` file; see :func:`parse_labels`. A missing file is an error."""
    path = Path(path)
    text = read_ascii(path, "label")
    return parse_labels(text, path, with_score=with_score)


def _fmt(v: float, decimals: int) -> str:
    return f"{v:.{decimals}f}"


def format_labels(labels: Labels, *, decimals: int = 2, score_decimals: int = 4) -> str:
    """KITTI text for ``labels``: ``%.2f`` numbers, integer occlusion, DontCare lines in the
    integer form the KITTI files use (``-1 -1 -10 ... -1 -1 -1 -1000 -1000 -1000 -10``).

    Reading this text back and formatting it again gives the same bytes.
    """
    out = []
    for i in range(len(labels)):
        typ = str(labels.type[i])
        vals = [
            labels.truncated[i],
            labels.alpha[i],
            *labels.bbox[i],
            *labels.dims_hwl[i],
            *labels.location[i],
            labels.rotation_y[i],
        ]
        if typ == "DontCare":
            f = [
                (_fmt(v, decimals) if j in (2, 3, 4, 5) or float(v) != int(v) else str(int(v)))
                for j, v in enumerate(vals)
            ]
        else:
            f = [_fmt(v, decimals) for v in vals]
        toks = [typ, f[0], str(int(labels.occluded[i])), *f[1:]]
        if labels.score is not None:
            toks.append(_fmt(labels.score[i], score_decimals))
        out.append(" ".join(toks) + "\n")
    return "".join(out)


def write_label(path: str | os.PathLike, labels: Labels, **fmt) -> None:
    """Write ``labels`` to ``path`` atomically (see :func:`format_labels`)."""
    atomic_write_text(path, format_labels(labels, **fmt))
