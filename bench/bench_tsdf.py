"""TSDF time per asset, and how good the ray-vote sign is against exact and libigl-style signs.

Run: ``.venv/bin/python bench/bench_tsdf.py`` (about 1-2 minutes on one core). Prints:

1. seconds per asset for ``mesh_to_tsdf`` at the default grid (parametric, the bundled CC0
   Quaternius cars, ApolloScape when ``../shared/data/car_models/apolloscape_license_unclear``
   exists), wall and CPU time;
2. seconds at the paper's grid (256 x 128 x 128) for one asset;
3. occupancy IoU of the sign methods:
   * watertight parametric cars: ray vote and winding number vs exact ray parity;
   * the same cars made open (5 % of faces dropped) with mixed winding (half flipped):
     ray vote vs winding number, both against the exact occupancy of the intact car;
   * open multi-part CC0 / ApolloScape meshes (no exact answer): ray vote vs winding number
     (``> 0.5``) and vs a voxelised fill (surface voxels + ``binary_fill_holes``).

The winding number is the generalised winding number of Jacobson et al. (what libigl's
``igl.winding_number`` computes); libigl is used when importable, else augkit's numpy
reference :func:`augkit.shape.tsdf.winding_number`, on a coarser grid to keep it short.
Never fails on a time.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the figures claim
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from scipy import ndimage  # noqa: E402

from augkit.shape.assets import QUATERNIUS_MANIFEST, apolloscape_manifest, load_asset, read_manifest  # noqa: E402
from augkit.shape.grid import GridSpec, metric_to_normalised, normalised_to_metric  # noqa: E402
from augkit.shape.parametric import parametric_asset  # noqa: E402
from augkit.shape.tsdf import mesh_to_tsdf, parity_occupancy, surface_samples, winding_number  # noqa: E402

try:  # optional: the real libigl, if someone has it installed
    import igl  # type: ignore

    def _wn(mesh, pts):
        return igl.winding_number(
            np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), pts
        )

    WN_NAME = "libigl winding_number"
except ImportError:
    _wn = winding_number
    WN_NAME = "winding number (numpy reference)"


def _iou(a, b) -> float:
    u = (a | b).sum()
    return float((a & b).sum() / u) if u else 1.0


def _time(mesh, grid):
    w, c = time.perf_counter(), time.process_time()
    t = mesh_to_tsdf(mesh, grid)
    return t, time.perf_counter() - w, time.process_time() - c


def _fill(mesh, grid):
    v = metric_to_normalised(mesh.vertices, mesh.extents)
    pts, _ = surface_samples(v, mesh.faces, 0.25 * grid.spacing.min())
    ijk = np.rint((pts - grid.lo) / grid.spacing).astype(int)
    ok = np.all((ijk >= 0) & (ijk < grid.shape), axis=1)
    shell = np.zeros(grid.shape, dtype=bool)
    shell[tuple(ijk[ok].T)] = True
    return shell, ndimage.binary_fill_holes(shell)


def _wn_occ(mesh, grid, dims=None):
    """Winding number > 0.5 on the grid; only points inside the AABB are evaluated (O(N F))."""
    dims = mesh.extents if dims is None else dims
    pts_n = grid.points()
    box = np.all(np.abs(pts_n) <= 0.5, axis=1)
    occ = np.zeros(len(pts_n), dtype=bool)
    occ[box] = _wn(mesh, normalised_to_metric(pts_n[box], dims)) > 0.5
    return occ.reshape(grid.shape)


def _damage(mesh, rng, flip_half):
    """Drop 5 % of the faces (and flip half of the rest), every face with its own vertices."""
    faces = mesh.faces[rng.random(len(mesh.faces)) > 0.05].copy()
    if flip_half:
        flip = rng.random(len(faces)) < 0.5
        faces[flip] = faces[flip][:, ::-1]
    v = mesh.vertices[faces].reshape(-1, 3)
    return trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3), process=False)


def main() -> None:
    grid = GridSpec()
    print(f"mesh_to_tsdf at the default grid {grid.shape} (pad {grid.pad}, truncation {grid.truncation}), one thread")
    print(f"{'asset':34s} {'faces':>6s} {'wall s':>7s} {'cpu s':>6s} {'occupied':>8s}")
    groups = {}
    par = [parametric_asset(c, i) for c in ("small_car", "car", "large_car", "suv") for i in range(3)]
    groups["parametric"] = [(r.name, m) for r, m in par]
    groups["quaternius"] = [(r.name, load_asset(r)) for r in read_manifest(QUATERNIUS_MANIFEST)]
    apollo = apolloscape_manifest()
    groups["apolloscape"] = [(r.name, load_asset(r)) for r in apollo[:20]]
    for g, items in groups.items():
        walls = []
        for name, mesh in items:
            t, wall, cpu = _time(mesh, grid)
            walls.append(wall)
            print(f"{name:34s} {len(mesh.faces):6d} {wall:7.3f} {cpu:6.3f} {np.mean(t < 0):8.3f}")
        if walls:
            print(f"== {g}: {len(walls)} assets, mean {np.mean(walls):.3f} s, max {np.max(walls):.3f} s per asset")
        else:
            print(f"== {g}: not present, skipped")

    paper = GridSpec(shape=(256, 128, 128))
    name, mesh = groups["parametric"][4]
    _, wall, cpu = _time(mesh, paper)
    print(f"\npaper grid {paper.shape}: {name} ({len(mesh.faces)} faces) {wall:.1f} s wall, {cpu:.1f} s cpu")

    coarse = GridSpec(shape=(24, 12, 12))
    print(
        f"\nsign methods, occupancy IoU vs exact parity of the intact car; ray vote on {grid.shape}, "
        f"{WN_NAME} on {coarse.shape} (vote there too in brackets)"
    )
    rng = np.random.default_rng(0)
    rows = []
    for name, mesh in groups["parametric"][::4]:
        exact, exact_c = parity_occupancy(mesh, grid), parity_occupancy(mesh, coarse)
        row = []
        for label, m in (
            ("watertight", mesh),
            ("open", _damage(mesh, rng, False)),
            ("open+mixed", _damage(mesh, rng, True)),
        ):
            vote = mesh_to_tsdf(m, grid, dims_lhw=mesh.extents) < 0
            vote_c = mesh_to_tsdf(m, coarse, dims_lhw=mesh.extents) < 0
            wn_c = _wn_occ(m, coarse, mesh.extents)
            row += [_iou(vote, exact), _iou(vote_c, exact_c), _iou(wn_c, exact_c)]
            print(f"{name:26s} {label:11s} vote {row[-3]:.4f} ({row[-2]:.4f})  WN {row[-1]:.4f}")
        rows.append(row)
    r = np.array(rows).mean(axis=0)
    print(
        f"== parametric mean IoU vs exact: watertight vote {r[0]:.4f} WN {r[2]:.4f}; open vote {r[3]:.4f} "
        f"WN {r[5]:.4f}; open+mixed winding vote {r[6]:.4f} WN {r[8]:.4f}"
    )
    for g in ("quaternius", "apolloscape"):
        items = groups[g][:3]
        for name, mesh in items:
            vote = mesh_to_tsdf(mesh, grid) < 0
            shell, fill = _fill(mesh, grid)
            vote_c = mesh_to_tsdf(mesh, coarse) < 0
            wn_c = _wn_occ(mesh, coarse)
            print(
                f"{name:34s} open, {len(mesh.split(only_watertight=False)):4d} parts: occupied vote {vote.mean():.3f} "
                f"fill {fill.mean():.3f} WN(coarse) {wn_c.mean():.3f} | IoU vote|shell vs fill "
                f"{_iou(vote | shell, fill):.3f}, "
                f"vote vs WN {_iou(vote_c, wn_c):.3f}"
            )


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"\nbench_tsdf total {time.perf_counter() - t0:.0f} s")
