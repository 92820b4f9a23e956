r"""The fit objective of a shape latent against one car's LIDAR points and instance mask.

Everything is evaluated on decoded TSDFs (batched: ``(B, X, Y, Z)``, the normalised grid of
:mod:`augkit.shape.grid`), sampled **trilinearly** at points fixed per instance, so one
objective evaluation costs a gather, not a mesh. TSDF values are in units of the grid's
truncation (``[-1, 1]``, negative inside).

Terms (each a mean, so their size does not depend on the number of points):

``lidar``
    Geman-McClure ``rho(v) = v^2 / (v^2 + c^2)`` of the TSDF at the car's points moved into
    the grid by the label pose and dims, averaged with the same on the points **mirrored**
    across the car's length-height plane (``z -> -z``; KITTI sees one side of a car), the
    mirrored ones weighted by :attr:`FitConfig.w_mirror`.
``free_space``
    ``mean max(0, -v)`` over samples that must be outside the car: along each LIDAR ray
    :attr:`FitConfig.free_offsets_m` in front of the car's hits, and along every ray that
    crosses the box and hits something behind it.
``mask``
    ``1 - soft IoU`` of the silhouette and the mask on a cell grid over the 2D box (plus
    10 %): each voxel centre of the grid is projected once with ``P2`` at the label pose;
    a cell's occupancy is ``sigmoid(-min v / tau)`` over the voxels landing in it; the
    target is the mask's pixel fraction in the cell divided by :attr:`FitConfig.mask_cover`
    (clipped to 1: the occupancy means "some of the shape lands here"); cells mostly
    covered by nearer objects (or outside the image) are left out.
``prior``
    squared geodesic angle (rad^2) between the latent and the median the search started from.

``objective = w_lidar * lidar + w_free * free_space + w_mask * mask + w_prior * prior``.
The default weights were chosen on the known-answer benchmark (``bench/bench_annotate.py``),
never on real frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augkit.geometry import box_dims_lhw, box_extents, project, ray_box_slabs, yaw_to_matrix
from augkit.shape.grid import GridSpec, metric_to_normalised, normalised_to_metric

TERMS = ("lidar", "free_space", "mask", "prior")


@dataclass(frozen=True)
class FitConfig:
    """Weights of the objective and settings of the greedy search."""

    w_lidar: float = 1.0
    """Weight of the LIDAR term."""
    w_mirror: float = 0.7
    """Weight of the mirrored points relative to the seen ones inside the LIDAR term."""
    w_free: float = 2.0
    """Weight of the free-space term."""
    w_mask: float = 1.0
    """Weight of the mask term."""
    w_prior: float = 0.25
    """Weight of the prior (per rad^2)."""
    robust_scale: float = 0.25
    """Geman-McClure scale c of the LIDAR term, in TSDF units (truncation = 1)."""
    free_offsets_m: tuple[float, ...] = (0.1, 0.25, 0.5)
    """Distances (m) in front of each hit, along its ray, that must be free."""
    max_points: int = 1200
    """Car points used by the objective (evenly subsampled beyond this)."""
    max_free: int = 3000
    """Free-space samples used (evenly subsampled beyond this)."""
    mask_cells: int = 40
    """Cells along the longer side of the mask region."""
    tau: float = 0.1
    """Softness of the silhouette (TSDF units)."""
    mask_cover: float = 0.3
    """A cell counts as fully in the mask from this covered fraction on (linear below)."""
    mask_voxel_stride: int = 2
    """Every n-th voxel along each axis is projected for the silhouette (cells are at least
    that coarse, so the silhouette has no holes)."""
    use_lidar: bool = True
    """Use the LIDAR and free-space terms (False: mask-only fit)."""
    use_mask: bool = True
    """Use the mask term (False: LIDAR-only fit)."""
    # -- greedy search --
    search: str = "linearised"
    """``"linearised"``: greedy moves scored on a first-order model of the decoder around the
    current latent (2-5 decodes per move, verified by a true decode); ``"plain"``: every
    proposal decoded (see :mod:`augkit.annotate.search`)."""
    probe: float = 0.05
    """Finite-difference step (rad) of the linear model."""
    outer: int = 8
    """Linearised search: verified moves (one decode each) per start."""
    rebuild: float = 0.2
    """Linearised search: rebuild a start's chart (d - 1 decodes) beyond this distance (rad) from its centre."""
    inner_rounds: int = 8
    """Linearised search: greedy rounds on each model."""
    candidates: int = 12
    """Proposals per start per round (plain search: all starts' proposals are decoded in one batch)."""
    rounds: int = 12
    """Search rounds."""
    keep_starts: int = 2
    """Starts still searched after :attr:`prune_after` rounds (the best ones)."""
    prune_after: int = 2
    """Rounds run from every median before the worst starts are dropped."""
    step0: float = 0.25
    """Initial step on the sphere, radians."""
    step_min: float = 0.01
    """A start stops when its step falls below this (radians)."""
    shrink: float = 0.5
    """Step factor after a round without improvement."""
    grow: float = 1.25
    """Step factor after an improving round."""


def _trilinear_setup(points_n: np.ndarray, grid: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """Flat voxel indices (P, 8) int64 and weights (P, 8) float32 of trilinear interpolation.

    Points outside the grid are clamped to its border (where the TSDF is "outside").
    """
    shape = np.asarray(grid.shape)
    f = (points_n - grid.lo) / grid.spacing
    f = np.clip(f, 0.0, shape - 1 - 1e-6)
    i0 = np.floor(f).astype(np.int64)
    t = f - i0
    idx, wts = [], []
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                ii = i0 + [dx, dy, dz]
                idx.append((ii[:, 0] * shape[1] + ii[:, 1]) * shape[2] + ii[:, 2])
                wx = t[:, 0] if dx else 1 - t[:, 0]
                wy = t[:, 1] if dy else 1 - t[:, 1]
                wz = t[:, 2] if dz else 1 - t[:, 2]
                wts.append(wx * wy * wz)
    return np.stack(idx, 1), np.stack(wts, 1).astype(np.float32)


def sample_tsdf(flat: np.ndarray, idx: np.ndarray, wts: np.ndarray) -> np.ndarray:
    """(B, V) flattened TSDFs at precomputed trilinear stencils -> (B, P)."""
    return np.einsum("bpk,pk->bp", flat[:, idx], wts)


def _subsample(a: np.ndarray, n: int) -> np.ndarray:
    if len(a) <= n:
        return a
    return a[np.linspace(0, len(a) - 1, n).astype(np.int64)]


def sphere_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rows of unit vectors a (B, d) and b (B, d) or (d,)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0))


@dataclass(frozen=True, eq=False)
class FitProblem:
    """Everything the objective needs about one instance, precomputed (see the module docstring)."""

    grid: GridSpec
    dims_lhw: np.ndarray
    cfg: FitConfig
    n_points: int
    pts: tuple | None
    """(idx, wts) trilinear stencils of the seen points, or None."""
    mirrored: tuple | None
    free: tuple | None
    mask_vox: np.ndarray | None
    """Voxel flat indices sorted by cell (only voxels landing in used cells)."""
    mask_starts: np.ndarray | None
    """reduceat offsets into mask_vox, one per used cell that has voxels."""
    mask_target: np.ndarray | None
    """(C,) target fraction of the cells that have voxels."""
    mask_weight: np.ndarray | None
    """(C,) weight of those cells."""
    mask_const_union: float = 0.0
    """Union contribution of used cells no voxel reaches (target only)."""

    @property
    def has_lidar(self) -> bool:
        return self.pts is not None

    @property
    def has_mask(self) -> bool:
        return self.mask_vox is not None

    def sample(self, tsdfs: np.ndarray) -> dict:
        """The TSDF values the objective reads: {"pts", "mirrored", "free": (B, P) at the stencils,
        "vox": (B, V) at the mask voxels}, each only where the instance has that evidence."""
        B = len(tsdfs)
        flat = np.asarray(tsdfs).reshape(B, -1)
        out = {}
        for name in ("pts", "mirrored", "free"):
            st = getattr(self, name)
            if st is not None:
                out[name] = sample_tsdf(flat, *st)
        if self.mask_vox is not None:
            out["vox"] = flat[:, self.mask_vox]
        return out

    def score(self, values: dict, latents: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, dict]:
        """Objective from :meth:`sample`'s values (or a linear model of them) and the latents."""
        c = self.cfg
        B = len(latents)
        zero = np.zeros(B)
        terms = {t: zero.copy() for t in TERMS}
        if "pts" in values and c.use_lidar:
            s2 = c.robust_scale**2
            v = np.clip(values["pts"].astype(np.float64), -1.0, 1.0)
            r = (v * v / (v * v + s2)).mean(1)
            vm = np.clip(values["mirrored"].astype(np.float64), -1.0, 1.0)
            rm = (vm * vm / (vm * vm + s2)).mean(1)
            terms["lidar"] = (r + c.w_mirror * rm) / (1.0 + c.w_mirror)
            if "free" in values:
                terms["free_space"] = np.maximum(-np.clip(values["free"].astype(np.float64), -1.0, 1.0), 0.0).mean(1)
        if "vox" in values and c.use_mask:
            mn = np.minimum.reduceat(values["vox"], self.mask_starts, axis=1).astype(np.float64)
            occ = 1.0 / (1.0 + np.exp(np.clip(mn / c.tau, -50, 50)))
            t, w = self.mask_target, self.mask_weight
            inter = (occ * t * w).sum(1)
            union = ((occ + t - occ * t) * w).sum(1) + self.mask_const_union
            terms["mask"] = 1.0 - inter / np.maximum(union, 1e-9)
        terms["prior"] = sphere_angle(np.asarray(latents, np.float64), np.asarray(start, np.float64)) ** 2
        obj = (
            c.w_lidar * terms["lidar"]
            + c.w_free * terms["free_space"]
            + c.w_mask * terms["mask"]
            + c.w_prior * terms["prior"]
        )
        return obj, terms

    def evaluate(self, tsdfs: np.ndarray, latents: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, dict]:
        """Objective of B decoded shapes.

        Parameters
        ----------
        tsdfs : (B, X, Y, Z) float32 decoded TSDFs.
        latents : (B, d) their latents; start : (B, d) or (d,) the medians they started from.

        Returns
        -------
        objective (B,) float64 and {term: (B,) float64}.
        """
        return self.score(self.sample(tsdfs), latents, start)


def build_problem(
    box: np.ndarray,
    points_obj: np.ndarray,
    origin_obj: np.ndarray,
    through_obj: np.ndarray,
    mask: np.ndarray | None,
    ignore: np.ndarray | None,
    P2: np.ndarray,
    bbox: np.ndarray,
    grid: GridSpec,
    cfg: FitConfig = FitConfig(),
) -> FitProblem:
    """Precompute the objective of one instance.

    Parameters
    ----------
    box : (7,) ``x, y, z, h, w, l, ry`` of the label (camera frame, m, rad).
    points_obj : (N, 3) the car's points (ground removed), canonical object frame, metres.
    origin_obj : (3,) LIDAR origin in the object frame.
    through_obj : (R, 3) hits behind the box of rays that cross it, object frame.
    mask : (H, W) bool visible pixels of the car, or None.
    ignore : (H, W) bool pixels of nearer objects (not penalised), or None.
    P2 : (3, 4) projection of image_2; bbox : (4,) the label's 2D box ``x1 y1 x2 y2``.
    grid : the shape space's grid.
    """
    box = np.asarray(box, np.float64)
    dims = box_dims_lhw(box)
    pts = mirrored = free = None
    n_points = len(points_obj)
    if n_points:
        p = _subsample(np.asarray(points_obj, np.float64), cfg.max_points)
        pn = metric_to_normalised(p, dims)
        pts = _trilinear_setup(pn, grid)
        mirrored = _trilinear_setup(pn * [1.0, 1.0, -1.0], grid)
        # Free space in front of each hit along its ray, and along rays through the box.
        d = p - origin_obj
        r = np.linalg.norm(d, axis=1, keepdims=True)
        u = d / r
        samples = [p - off * u for off in cfg.free_offsets_m]
        if len(through_obj):
            q = np.asarray(through_obj, np.float64)
            dq = q - origin_obj
            rq = np.linalg.norm(dq, axis=1, keepdims=True)
            uq = dq / rq
            t_in, t_out = ray_box_slabs(origin_obj, uq, *box_extents(dims))
            t_out = np.minimum(t_out, rq[:, 0] - 0.1)
            for f in (0.125, 0.375, 0.625, 0.875):
                t = t_in + f * (t_out - t_in)
                ok = t_out > t_in
                samples.append(origin_obj + t[ok, None] * uq[ok])
        fs = np.concatenate(samples, 0)
        fn = metric_to_normalised(fs, dims)
        inside_grid = (np.abs(fn) <= 0.5 + grid.pad).all(1)
        fn = _subsample(fn[inside_grid], cfg.max_free)
        if len(fn):
            free = _trilinear_setup(fn, grid)
    mvox = mstarts = mt = mw = None
    const_u = 0.0
    if mask is not None and mask.any():
        H, W = mask.shape
        x1, y1, x2, y2 = bbox
        ex, ey = 0.1 * (x2 - x1) + 2, 0.1 * (y2 - y1) + 2
        rx1, ry1 = int(max(0, np.floor(x1 - ex))), int(max(0, np.floor(y1 - ey)))
        rx2, ry2 = int(min(W - 1, np.ceil(x2 + ex))), int(min(H - 1, np.ceil(y2 + ey)))
        # Voxel centres -> pixels at the label pose.
        st = max(1, int(cfg.mask_voxel_stride))
        all_idx = np.arange(int(np.prod(grid.shape))).reshape(grid.shape)[::st, ::st, ::st].ravel()
        vn = grid.points()[all_idx]
        vm = normalised_to_metric(vn, dims)
        R = yaw_to_matrix(box[6])
        vc = vm @ R.T + box[:3]
        uv, depth = project(vc, P2)
        # Cell size: at least the voxels' projected spacing (no holes) and the region / mask_cells.
        sp = st * (
            normalised_to_metric(grid.spacing[None] + grid.lo, dims)[0] - normalised_to_metric(grid.lo[None], dims)[0]
        )
        f = P2[0, 0]
        zmin = max(float(depth.min()), 0.5)
        vox_px = f * float(np.max(sp)) / zmin
        side = max(rx2 - rx1 + 1, ry2 - ry1 + 1)
        cs = max(1.0, side / cfg.mask_cells, vox_px)
        nx = int(np.ceil((rx2 - rx1 + 1) / cs))
        ny = int(np.ceil((ry2 - ry1 + 1) / cs))
        # Per-cell target and ignore fractions (pixels binned into cells).
        yy, xx = np.mgrid[ry1 : ry2 + 1, rx1 : rx2 + 1]
        cell_pix = (
            np.floor((yy - ry1) / cs).astype(np.int64) * nx + np.floor((xx - rx1) / cs).astype(np.int64)
        ).ravel()
        npix = np.bincount(cell_pix, minlength=nx * ny).astype(np.float64)
        tgt = np.bincount(
            cell_pix, weights=mask[ry1 : ry2 + 1, rx1 : rx2 + 1].ravel().astype(np.float64), minlength=nx * ny
        )
        ign = (
            np.zeros(nx * ny)
            if ignore is None
            else np.bincount(
                cell_pix, weights=ignore[ry1 : ry2 + 1, rx1 : rx2 + 1].ravel().astype(np.float64), minlength=nx * ny
            )
        )
        with np.errstate(invalid="ignore", divide="ignore"):
            tfrac = np.where(npix > 0, tgt / npix, 0.0)
            # The silhouette's cell occupancy means "some of the shape projects here", so
            # compare it with "the mask covers a fair part of the cell", not with the fraction.
            tfrac = np.clip(tfrac / cfg.mask_cover, 0.0, 1.0)
            ifrac = np.where(npix > 0, ign / npix, 1.0)
        used = (ifrac < 0.5) & (npix > 0)
        ok = (
            (depth > 0.1)
            & (uv[:, 0] >= rx1 - 0.5)
            & (uv[:, 0] < rx2 + 0.5)
            & (uv[:, 1] >= ry1 - 0.5)
            & (uv[:, 1] < ry2 + 0.5)
        )
        cx = np.clip(np.floor((uv[ok, 0] + 0.5 - rx1) / cs).astype(np.int64), 0, nx - 1)
        cy = np.clip(np.floor((uv[ok, 1] + 0.5 - ry1) / cs).astype(np.int64), 0, ny - 1)
        vcell = cy * nx + cx
        vidx = all_idx[ok]
        keep = used[vcell]
        vcell, vidx = vcell[keep], vidx[keep]
        order = np.lexsort((vidx, vcell))
        vcell, vidx = vcell[order], vidx[order]
        cells, starts = np.unique(vcell, return_index=True)
        w = 1.0 - ifrac
        reached = np.zeros(nx * ny, bool)
        reached[cells] = True
        const_u = float((tfrac * w)[used & ~reached].sum())
        if len(cells):
            mvox, mstarts, mt, mw = vidx, starts, tfrac[cells], w[cells]
    return FitProblem(grid, dims, cfg, n_points, pts, mirrored, free, mvox, mstarts, mt, mw, const_u)
