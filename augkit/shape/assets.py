r"""Car assets: manifest records, importers, and the canonical car frame.

Canonical car frame
-------------------
Every asset is brought to the frame of :mod:`augkit.shape.grid` (the KITTI object frame):

* **x forward** — along the car's length, the front of the car (headlights) at ``+x``;
* **y down** — up is ``-y``; the car spans ``y in [-h, 0]``;
* **z left** — ``z = x cross y`` (right-handed), ``+z`` is the car's left;
* **origin** at the centre of the bottom face of the mesh's axis-aligned bounding box
  (x and z centred, lowest point at ``y = 0``), **metres**; :func:`load_asset` then centres
  file meshes on their *body* box (:func:`body_box`: side mirrors excluded, as KITTI's
  label widths exclude them), the box a record's ``dims_lhw`` describes.

A source frame is described by ``units`` (``m``, ``cm``, ``mm``, ``in``), ``up_axis`` (a signed
axis, e.g. ``+z``), ``length_axis`` (``x``, ``y`` or ``z``) and ``forward_sign`` (``+1`` when the
front of the car is at ``+length_axis``). :func:`to_canonical` builds the proper rotation with
rows ``(forward, -up, up x forward)`` (never a mirror), scales, and recentres.

Forward direction per source (checked from data, see ``tests/shape/test_assets.py``):

* Quaternius "Realistic" pack: cm, ``+z`` up, length along ``y``, **front at +y** — the
  ``Headlights`` material sits at ``+y`` and ``TailLights`` at ``-y`` in all 8 meshes.
* ApolloScape JSON: metres, x width, ``y`` down, length along ``z``, **front at +z** — in 66 of
  the 67 models the roof (top 5 % of heights) lies at ``-z``, in all 67 the end at ``+z`` is
  lower (hood) than the one at ``-z`` (trunk / hatch), and :func:`front_score` of the
  canonical mesh is above 0.1 for all 67: the shape of a car with its nose at ``+z``.
* The parametric family (:mod:`augkit.shape.parametric`) is generated in the canonical frame.

:func:`front_score` is that heuristic as a function (positive when the front is at ``+x``).

Manifest
--------
CSV with a fixed header (:data:`MANIFEST_COLUMNS`), one asset per line; described in
``assets_spec/README.md``. Paths are relative to the repository root (or absolute). Parametric
assets have ``path = parametric:<class>/<index>?seed=<seed>`` and are regenerated, not stored.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from pathlib import Path

import numpy as np
import trimesh

from augkit import resources
from augkit.errors import ShapeSpaceError
from augkit.geometry.body import car_body_box
from augkit.io import atomic_write_text
from augkit.shape.asset_record import CAR_CLASSES, AssetRecord, parse_frame
from augkit.shape.parametric import parametric_asset, sample_family

__all__ = [
    "CAR_CLASSES",
    "MANIFEST_COLUMNS",
    "REPO_ROOT",
    "APOLLOSCAPE_DIR",
    "QUATERNIUS_DIR",
    "QUATERNIUS_MANIFEST",
    "AssetRecord",
    "read_manifest",
    "write_manifest",
    "load_mesh",
    "load_apolloscape_json",
    "apolloscape_manifest",
    "to_canonical",
    "front_score",
    "body_box",
    "bundled_manifest",
    "load_asset",
]

#: Bundle root (the checkout, or the copy inside an installed wheel: augkit.resources);
#: relative manifest paths other than ``data/...`` resolve against it.
REPO_ROOT = resources.bundle_root()

#: Where the ApolloScape JSON cars are looked for (``$AUGKIT_APOLLOSCAPE``, else under the
#: data folder; never copied into the repository), when this module is imported.
APOLLOSCAPE_DIR = resources.apolloscape_dir()

#: The bundled CC0 meshes and their manifest (under ``$AUGKIT_DATA`` when it is set).
QUATERNIUS_DIR = resources.quaternius_dir()
QUATERNIUS_MANIFEST = QUATERNIUS_DIR / "manifest.csv"

MANIFEST_COLUMNS = (
    "name",
    "source",
    "licence",
    "car_class",
    "length_m",
    "height_m",
    "width_m",
    "width_mirrors_m",
    "path",
    "units",
    "up_axis",
    "length_axis",
    "forward_sign",
    "notes",
)

#: The header before ``width_mirrors_m`` existed; still read (the mirror width is then ``width_m``).
MANIFEST_COLUMNS_V1 = tuple(c for c in MANIFEST_COLUMNS if c != "width_mirrors_m")

# ----------------------------------------------------------------------------- manifest I/O


def read_manifest(path: str | os.PathLike) -> list[AssetRecord]:
    """Read a manifest CSV strictly.

    Parameters
    ----------
    path : path-like
        CSV with exactly the header :data:`MANIFEST_COLUMNS`.

    Returns
    -------
    list of AssetRecord
        In file order.

    Raises
    ------
    ShapeSpaceError
        Missing file, wrong header, wrong field count, bad value or duplicate name; the
        message names ``path:line`` and the bad token.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ShapeSpaceError(f"{path}: cannot read manifest: {e.strerror}") from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise ShapeSpaceError(f"{path}:1: empty manifest, expected header {','.join(MANIFEST_COLUMNS)}") from None
    columns = tuple(h.strip() for h in header)
    if columns not in (MANIFEST_COLUMNS, MANIFEST_COLUMNS_V1):
        raise ShapeSpaceError(f"{path}:1: header {','.join(header)!r} != expected {','.join(MANIFEST_COLUMNS)!r}")
    records, seen = [], {}
    for row in reader:
        line = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(columns):
            raise ShapeSpaceError(f"{path}:{line}: expected {len(columns)} fields, got {len(row)}: {row!r}")
        v = dict(zip(columns, (c.strip() for c in row)))
        v.setdefault("width_mirrors_m", v["width_m"])
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", v["name"]):
            raise ShapeSpaceError(f"{path}:{line}: bad name {v['name']!r} (letters, digits, _ - . only)")
        if v["name"] in seen:
            raise ShapeSpaceError(f"{path}:{line}: duplicate name {v['name']!r} (first on line {seen[v['name']]})")
        seen[v["name"]] = line
        dims = []
        for col in ("length_m", "height_m", "width_m", "width_mirrors_m"):
            try:
                d = float(v[col])
            except ValueError:
                raise ShapeSpaceError(f"{path}:{line}: {col} must be a number, got {v[col]!r}") from None
            if not (np.isfinite(d) and d > 0):
                raise ShapeSpaceError(f"{path}:{line}: {col} must be > 0, got {v[col]!r}")
            dims.append(d)
        width_mirrors = dims.pop()
        if width_mirrors < dims[2]:
            raise ShapeSpaceError(f"{path}:{line}: width_mirrors_m {v['width_mirrors_m']!r} < width_m {v['width_m']!r}")
        if v["forward_sign"] not in ("1", "+1", "-1"):
            raise ShapeSpaceError(f"{path}:{line}: forward_sign must be +1 or -1, got {v['forward_sign']!r}")
        if not v["path"]:
            raise ShapeSpaceError(f"{path}:{line}: empty path")
        try:
            rec = AssetRecord(
                name=v["name"],
                source=v["source"],
                licence=v["licence"],
                car_class=v["car_class"],
                dims_lhw=tuple(dims),
                width_mirrors=width_mirrors,
                path=v["path"],
                notes=v["notes"],
                units=v["units"],
                up_axis=v["up_axis"],
                length_axis=v["length_axis"],
                forward_sign=int(v["forward_sign"]),
            )
        except ShapeSpaceError as e:
            raise ShapeSpaceError(f"{path}:{line}: {e}") from None
        records.append(rec)
    return records


def write_manifest(records: list[AssetRecord], path: str | os.PathLike) -> None:
    """Write records as a manifest CSV that :func:`read_manifest` reads back identically.

    Dimensions are written with ``repr`` precision so the round trip is exact.
    """
    names = [r.name for r in records]
    if len(set(names)) != len(names):
        raise ShapeSpaceError(f"duplicate asset names: {sorted({n for n in names if names.count(n) > 1})}")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(MANIFEST_COLUMNS)
    for r in records:
        w.writerow(
            [
                r.name,
                r.source,
                r.licence,
                r.car_class,
                repr(r.dims_lhw[0]),
                repr(r.dims_lhw[1]),
                repr(r.dims_lhw[2]),
                repr(r.width_mirrors),
                r.path,
                r.units,
                r.up_axis,
                r.length_axis,
                f"{r.forward_sign:+d}",
                r.notes,
            ]
        )
    atomic_write_text(path, buf.getvalue())


# ----------------------------------------------------------------------------- frames


def to_canonical(
    mesh: trimesh.Trimesh,
    *,
    units: str = "m",
    up_axis: str = "-y",
    length_axis: str = "x",
    forward_sign: int = 1,
) -> trimesh.Trimesh:
    """Bring a mesh from its source frame into the canonical car frame.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Vertices in the source frame and unit.
    units, up_axis, length_axis, forward_sign
        The source frame (see the module docstring). The defaults describe the canonical
        frame itself, so then only the recentring happens.

    Returns
    -------
    trimesh.Trimesh
        New mesh (geometry only), x forward, y down, z left, origin at the bottom centre of
        its AABB, metres. Faces are unchanged (a proper rotation keeps the winding).
    """
    scale, up, fwd = parse_frame(units, up_axis, length_axis, forward_sign)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if len(v) == 0 or len(mesh.faces) == 0:
        raise ShapeSpaceError("cannot canonicalise an empty mesh")
    R = np.stack([fwd, -up, np.cross(up, fwd)])  # rows: canonical x, y, z in source coordinates
    vc = (v @ R.T) * scale
    lo, hi = vc.min(axis=0), vc.max(axis=0)
    vc = vc - np.array([0.5 * (lo[0] + hi[0]), hi[1], 0.5 * (lo[2] + hi[2])])
    return trimesh.Trimesh(vc, np.asarray(mesh.faces), process=False)


def body_box(mesh_canonical: trimesh.Trimesh) -> tuple[trimesh.Trimesh, tuple[float, float, float], float]:
    """KITTI's box of a canonical car: the body without its side mirrors (the rule:
    :func:`augkit.geometry.body.car_body_box`), and the mesh recentred on it.

    Parameters
    ----------
    mesh_canonical : trimesh.Trimesh
        Canonical frame (x forward, y down, z left, origin at the AABB bottom centre), metres.

    Returns
    -------
    mesh : trimesh.Trimesh
        The same mesh shifted along z so that the origin is the bottom centre of the body box
        (x and y unchanged; mirrors may stick out of ``[-w/2, w/2]``).
    dims_lhw : (l, h, w) float
        Length and height of the whole car, width of the body without mirrors, metres.
    width_mirrors : float
        Full width with the mirrors (the AABB's z extent), metres; equals ``w`` without mirrors.
    """
    v = np.asarray(mesh_canonical.vertices, dtype=np.float64)
    dims, zc, width_mirrors = car_body_box(v)
    out = trimesh.Trimesh(v - np.array([0.0, 0.0, zc]), np.asarray(mesh_canonical.faces), process=False)
    out.metadata.update(mesh_canonical.metadata)
    return out, dims, width_mirrors


def front_score(mesh_canonical: trimesh.Trimesh) -> float:
    """Heuristic evidence that the car's front is at ``+x``; positive when it is.

    Two cues, each a fraction of the length / height, summed: the roof (vertices in the top
    5 % of the height) lies behind the centre, and the body is lower over the front 15 % of
    the length (hood and nose) than over the rear 15 % (trunk deck or hatch).
    """
    v = np.asarray(mesh_canonical.vertices)
    x, hgt = v[:, 0], -v[:, 1]
    lo, hi = x.min(), x.max()
    L = hi - lo
    H = hgt.max() - hgt.min()
    top = hgt >= hgt.min() + 0.95 * H
    roof = -(x[top].mean() - 0.5 * (lo + hi)) / L
    front = hgt[x >= hi - 0.15 * L].max()
    rear = hgt[x <= lo + 0.15 * L].max()
    return float(roof + (rear - front) / H)


# ----------------------------------------------------------------------------- importers


def load_mesh(
    path: str | os.PathLike,
    *,
    units: str = "m",
    up_axis: str = "+y",
    length_axis: str = "z",
    forward_sign: int = 1,
) -> trimesh.Trimesh:
    """Load an OBJ / PLY / GLB / glTF / STL / OFF car and bring it to the canonical frame.

    Parameters
    ----------
    path : path-like
        The mesh file. Scenes (several parts, node transforms) are flattened into one mesh
        with their transforms applied; materials and textures are dropped.
    units, up_axis, length_axis, forward_sign
        The file's frame (defaults: glTF's metres, ``+y`` up, ``+z`` front). See
        :func:`to_canonical`.

    Returns
    -------
    trimesh.Trimesh
        Canonical frame, metres; possibly open and multi-part (use :func:`augkit.shape.tsdf.mesh_to_tsdf`).
    """
    path = Path(path)
    if not path.is_file():
        raise ShapeSpaceError(f"{path}: no such mesh file")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for bad files
        raise ShapeSpaceError(f"{path}: cannot load mesh: {e}") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ShapeSpaceError(f"{path}: file has no triangles")
    return to_canonical(loaded, units=units, up_axis=up_axis, length_axis=length_axis, forward_sign=forward_sign)


def _read_apolloscape(path: Path) -> tuple[str, np.ndarray, np.ndarray]:
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ShapeSpaceError(f"{path}: no such file") from None
    except json.JSONDecodeError as e:
        raise ShapeSpaceError(f"{path}:{e.lineno}: invalid JSON: {e.msg}") from None
    missing = [k for k in ("car_type", "vertices", "faces") if k not in doc]
    if missing:
        raise ShapeSpaceError(f"{path}: ApolloScape car JSON lacks key(s) {missing}")
    v = np.asarray(doc["vertices"], dtype=np.float64)
    f = np.asarray(doc["faces"], dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ShapeSpaceError(f"{path}: vertices must be (V, 3) and faces (F, 3), got {v.shape}, {f.shape}")
    if f.min() < 1 or f.max() > len(v):
        raise ShapeSpaceError(f"{path}: faces must be 1-based indices in [1, {len(v)}], got [{f.min()}, {f.max()}]")
    return str(doc["car_type"]), v, f - 1


def load_apolloscape_json(path: str | os.PathLike) -> trimesh.Trimesh:
    """Load an ApolloScape / ApolloCar3D car model (``car_type``, ``vertices``, 1-based ``faces``).

    The native frame is metres, x width, y down, z length with the front at ``+z``.

    Returns
    -------
    trimesh.Trimesh
        Canonical frame, metres; ``mesh.metadata["car_type"]`` is the source's type (``2x``,
        ``3x`` or ``SUV``).
    """
    path = Path(path)
    car_type, v, f = _read_apolloscape(path)
    mesh = to_canonical(trimesh.Trimesh(v, f, process=False), units="m", up_axis="-y", length_axis="z", forward_sign=1)
    mesh.metadata["car_type"] = car_type
    return mesh


def _class_from_type(car_type: str, length_m: float) -> str:
    # The proposal rule of ../shared/data/car_models/PROVENANCE.md.
    if car_type.upper() == "SUV":
        return "suv"
    if length_m < 4.3:
        return "small_car"
    if length_m >= 4.95:
        return "large_car"
    return "car"


def apolloscape_manifest(folder: str | os.PathLike | None = None) -> list[AssetRecord]:
    """Records for every ApolloScape JSON in ``folder`` (default
    :func:`augkit.resources.apolloscape_dir`; empty list when it is absent).

    The class is ``suv`` for ``car_type == "SUV"``, else by length (< 4.3 m ``small_car``,
    >= 4.95 m ``large_car``, else ``car``). Paths are relative to the repository root when the
    folder is under its parent (``../shared/...``), else absolute.
    """
    folder = resources.apolloscape_dir() if folder is None else Path(folder)
    if not folder.is_dir():
        return []
    out = []
    for p in sorted(folder.glob("*.json")):
        mesh, ext, width_mirrors = body_box(load_apolloscape_json(p))
        try:
            rel = os.path.relpath(p, REPO_ROOT)
        except ValueError:
            rel = str(p)
        out.append(
            AssetRecord(
                name="apollo_" + re.sub(r"[^A-Za-z0-9_.\-]", "_", p.stem),
                source="ApolloScape / ApolloCar3D car_models_json (Baidu)",
                licence="UNCLEAR: non-commercial research only; never redistribute",
                car_class=_class_from_type(mesh.metadata["car_type"], float(ext[0])),
                dims_lhw=(round(float(ext[0]), 4), round(float(ext[1]), 4), round(float(ext[2]), 4)),
                width_mirrors=round(width_mirrors, 4),
                path=rel,
                notes=f"car_type={mesh.metadata['car_type']}",
                units="m",
                up_axis="-y",
                length_axis="z",
                forward_sign=1,
            )
        )
    return out


# ----------------------------------------------------------------------------- bundled set


def bundled_manifest(n_per_class: int = 25, seed: int = 0) -> list[AssetRecord]:
    """Assets shipped with augkit: the 8 CC0 Quaternius cars, then the parametric family.

    Parameters
    ----------
    n_per_class, seed
        Size and seed of the parametric family (:func:`augkit.shape.parametric.sample_family`);
        the default gives 100 parametric cars.

    Returns
    -------
    list of AssetRecord
        Quaternius records read from ``data/car_models/quaternius_cc0/manifest.csv``, then the
        parametric ones (generated, ``path = parametric:...``). Load any with :func:`load_asset`.
    """
    records = read_manifest(QUATERNIUS_MANIFEST)
    records += [rec for rec, _ in sample_family(n_per_class, seed)]
    return records


_PARAMETRIC = re.compile(r"^parametric:([a-z_]+)/(\d+)\?seed=(-?\d+)$")


def load_asset(record: AssetRecord, root: str | os.PathLike | None = None) -> trimesh.Trimesh:
    """The canonical-frame mesh of a manifest record.

    Parametric records are regenerated; ``.json`` files are read as ApolloScape cars; any
    other file goes through :func:`load_mesh` with the record's frame fields; file meshes are
    then centred on their body box (:func:`body_box`: mirrors excluded), the frame in which
    ``record.dims_lhw`` is the box. Relative paths are resolved against ``root``; by default
    as bundled paths (:func:`augkit.resources.resolve_bundled`: ``data/...`` under the data
    folder, which ``AUGKIT_DATA`` moves; anything else under the bundle root).
    """
    m = _PARAMETRIC.match(record.path)
    if m:
        return parametric_asset(m.group(1), int(m.group(2)), int(m.group(3)))[1]
    if record.path.startswith("parametric:"):
        raise ShapeSpaceError(
            f"asset {record.name!r}: bad parametric path {record.path!r}, expected parametric:<class>/<i>?seed=<s>"
        )
    p = resources.resolve_bundled(record.path) if root is None else Path(root) / record.path
    if p.suffix.lower() == ".json":
        mesh = load_apolloscape_json(p)
    else:
        mesh = load_mesh(
            p,
            units=record.units,
            up_axis=record.up_axis,
            length_axis=record.length_axis,
            forward_sign=record.forward_sign,
        )
    return body_box(mesh)[0]
