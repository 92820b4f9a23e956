"""Reading a mesh library (``MESHLIB/index.jsonl`` + GLBs, ``docs/pipeline_formats.md``) for render.

Every record is checked when the library is opened and every GLB is loaded once by
:meth:`MeshLibrary.validate` before anything is written, so a bad entry fails the run at the
start with one line naming ``index.jsonl:LINE`` and the file, never half-way through.

The quality gate (``render --min-mesh-quality``): a record whose ``quality.score`` (written
by extract-meshes, :mod:`augkit.formats.quality`) is below ``min_quality`` is left out of the
library (:attr:`MeshLibrary.excluded` says which and why). A record without ``quality`` (a
library from before format 2) is *ungraded*: it passes (:attr:`MeshLibrary.n_ungraded` counts
them; ``augkit render`` prints :meth:`MeshLibrary.ungraded_message` as one warning line after
the run and ``render_config.json`` records the count).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from augkit.errors import MeshLibraryError
from augkit.formats.meshlib import MeshRecord, read_index
from augkit.formats.quality import reasons
from augkit.geometry import box_extents
from augkit.geometry.body import car_body_box
from augkit.placement import MeshChoice

__all__ = ["MeshLibrary", "MeshRecord"]


class MeshLibrary:
    """The records of a mesh library and, per process, its loaded meshes (cached).

    Parameters
    ----------
    root : the MESHLIB folder (holding ``index.jsonl``).
    min_quality : the gate: records with ``quality.score`` below it are left out (0: none).

    Raises
    ------
    MeshLibraryError : no index, a line that is not a usable record (``path:line: reason``),
        a GLB that is missing, an empty library, or one whose every mesh fails the gate.
    """

    def __init__(self, root: str | os.PathLike, min_quality: float = 0.0):
        self.root = Path(root)
        self.min_quality = float(min_quality)
        #: (index line, file, reason) of each record the gate left out.
        self.excluded: list[tuple[int, str, str]] = []
        #: Records without a quality verdict (passed as unknown).
        self.n_ungraded = 0
        self.index_path = self.root / "index.jsonl"
        self.records: list[MeshRecord] = []
        every = read_index(self.index_path)  # MeshlibFormatError (a MeshLibraryError) naming index.jsonl:LINE
        for rec in every:
            if not (self.root / rec.file).is_file():
                raise MeshLibraryError(f"{rec.where}: mesh file {self.root / rec.file} does not exist")
            why = self._gate(rec)
            if why is None:
                self.records.append(rec)
            else:
                self.excluded.append((rec.line, rec.file, why))
        n_lines = len(every)
        if not n_lines:
            raise MeshLibraryError(f"{self.index_path}: the library has no meshes")
        if not self.records:
            i, f, why = self.excluded[0]
            raise MeshLibraryError(
                f"{self.index_path}: no mesh passes --min-mesh-quality {self.min_quality:g} ({len(self.excluded)} "
                f"excluded; line {i} {f}: {why}); lower it, or 0 to draw every mesh"
            )
        self._n_lines = n_lines
        self._cache: dict[int, object] = {}

    def ungraded_message(self) -> str:
        """One line for a person when the gate passed ungraded records, else ``""``."""
        if not self.n_ungraded or self.min_quality <= 0:
            return ""
        return (
            f"{self.index_path}: {self.n_ungraded} of {self._n_lines} meshes have no quality verdict (a library "
            f"from before format 2); the --min-mesh-quality gate passed them: rebuild the library with "
            f"`augkit extract-meshes` to grade them"
        )

    def _gate(self, rec: MeshRecord) -> str | None:
        """None when the record passes the gate, else the reason."""
        score = rec.quality_score  # (a malformed 'quality' is refused by the reader)
        if score is None:
            self.n_ungraded += 1
            return None
        if score >= self.min_quality:
            return None

        return f"quality {score:.2f} < {self.min_quality:g}" + (
            f" ({r})" if (r := reasons(rec.raw, self.min_quality)) else ""
        )

    def __len__(self) -> int:
        return len(self.records)

    def choice(self, index: int) -> MeshChoice:
        """Placement's view of record ``index`` (with the mesh's tight bounds and its body's
        z range without side mirrors; loads it)."""
        rec = self.records[index]
        return MeshChoice(
            index,
            rec.file,
            rec.dims_lhw,
            rec.alpha,
            np.asarray(self.mesh(index).bounds),
            self.body_z(index),
            rec.source_depth,
            rec.position,
        )

    def body_z(self, index: int) -> tuple[float, float]:
        """(z_min, z_max) of mesh ``index``'s body without side mirrors, m: KITTI label widths
        exclude mirrors (:func:`augkit.geometry.body.car_body_box`, the rule the shape space's
        training cars were measured with; cached)."""
        cache = self.__dict__.setdefault("_body_z", {})
        if index not in cache:
            (_, _, w), zc, _ = car_body_box(self.mesh(index).vertices)
            cache[index] = (zc - w / 2, zc + w / 2)
        return cache[index]

    def mesh(self, index: int):
        """The trimesh of record ``index`` (loaded once per process).

        Raises
        ------
        MeshLibraryError : the GLB does not load, has no faces, or does not fit the box of its
            ``dims_lhw`` (the label box the mesh came from: the mesh must lie inside it, 10 %
            of slack for mirrors and rounding, and fill at least 60 % of each extent; a mesh
            in the wrong frame or units fails this).
        """
        m = self._cache.get(index)
        if m is None:
            m = self._load(self.records[index])
            self._cache[index] = m
        return m

    def _load(self, rec: MeshRecord):
        import trimesh

        path = self.root / rec.file
        where = f"{self.index_path}:{rec.line} ({path})"
        try:
            m = trimesh.load(path, force="mesh")
        except Exception as e:  # trimesh raises many types on a broken file
            raise MeshLibraryError(f"{where}: mesh does not load ({type(e).__name__}: {e})") from None
        if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
            raise MeshLibraryError(f"{where}: mesh does not load (no triangles)")
        lo, hi = m.bounds
        box_lo, box_hi = box_extents(rec.dims_lhw)
        slack = 0.1 * rec.dims_lhw[[0, 1, 2]]
        ext = hi - lo
        if (lo < box_lo - slack).any() or (hi > box_hi + slack).any() or (ext < 0.6 * rec.dims_lhw).any():
            raise MeshLibraryError(
                f"{where}: mesh bounds {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()} do not fit the "
                f"object-frame box of dims_lhw {rec.dims_lhw.tolist()} (x forward, y down, z left, origin at the "
                f"bottom-face centre, metres)"
            )
        return m

    def max_bev_radius(self) -> float:
        """Largest bird's-eye circumradius (m) of any mesh's tight box, 1 % grown for the
        rounding of placed dimensions (loads every mesh once; cached)."""
        if getattr(self, "_max_bev_radius", None) is not None:
            return self._max_bev_radius
        r = 0.0
        for i in range(len(self)):
            lo, hi = np.asarray(self.mesh(i).bounds)
            r = max(r, 0.5 * float(np.hypot(hi[0] - lo[0], hi[2] - lo[2])))
        self._max_bev_radius = 1.01 * r + 0.01
        return self._max_bev_radius

    def validate(self, progress=None) -> None:
        """Load every mesh once (raises on the first bad one); ``progress`` wraps the iteration."""
        it = range(len(self))
        for i in progress(it) if progress else it:
            self.mesh(i)
