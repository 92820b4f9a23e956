r"""A CPU triangle rasteriser (numpy, vectorised): depth, face id and barycentrics per pixel.

Texturing needs visibility (which surface point does a pixel see?) for the car itself and for
what stands in front of it; a z-buffer computed here keeps :mod:`augkit.texture` free of
OpenGL (``augkit.render`` is the one GL module). The same raster draws the textured meshes
for the contact sheet and the known-answer tests.

Pixel convention (:mod:`augkit.geometry.conventions`): pixel centres sit at integer
coordinates, so pixel ``(row, col)`` samples the image point ``(u, v) = (col, row)``. A
triangle covers a pixel when that centre lies inside it (edges included). Depth is
interpolated perspective-correctly (``1 / depth`` is linear in the image), and so are the
barycentric weights returned for attribute interpolation.

All triangles are drawn whatever their winding (no back-face culling): the nearest surface
wins, which is what a visibility test needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Largest number of (triangle, pixel) candidates handled in one vectorised batch.
_BATCH = 2_000_000
_NO_FACE = np.iinfo(np.int64).max


@dataclass(frozen=True, eq=False)
class Raster:
    """The result of :func:`rasterize` over a window ``[x0, x1) x [y0, y1)`` of the image.

    ``depth`` (h, w) float64 metres (``inf`` where no triangle), ``face`` (h, w) int64 triangle
    index (-1 where none), ``bary`` (h, w, 3) float64 perspective-correct barycentric weights
    of the triangle's three corners (0 where none). Pixel ``(r, c)`` of the arrays is image
    pixel ``(y0 + r, x0 + c)``.
    """

    x0: int
    y0: int
    depth: np.ndarray
    face: np.ndarray
    bary: np.ndarray

    @property
    def window(self) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) in image pixels, end exclusive."""
        h, w = self.depth.shape
        return self.x0, self.y0, self.x0 + w, self.y0 + h

    @property
    def mask(self) -> np.ndarray:
        """(h, w) bool — pixels covered by a triangle."""
        return self.face >= 0

    def sample(self, uv: np.ndarray) -> np.ndarray:
        """Depth (metres, ``inf`` outside the window or where empty) at the pixels nearest to ``uv`` (N, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        h, w = self.depth.shape
        out = np.full(len(uv), np.inf)
        ok = np.isfinite(uv).all(1)
        c = np.zeros(len(uv), np.int64)
        r = np.zeros(len(uv), np.int64)
        c[ok] = np.floor(uv[ok, 0] + 0.5).astype(np.int64) - self.x0
        r[ok] = np.floor(uv[ok, 1] + 0.5).astype(np.int64) - self.y0
        ok &= (c >= 0) & (c < w) & (r >= 0) & (r < h)
        out[ok] = self.depth[r[ok], c[ok]]
        return out


def window_of(uv: np.ndarray, image_size: tuple[int, int], margin: int = 0) -> tuple[int, int, int, int]:
    """Integer pixel window (x0, y0, x1, y1), end exclusive, holding the points ``uv`` (N, 2), inside the image.

    Empty (x0 == x1 or y0 == y1) when no point lies in the image.
    """
    W, H = (int(s) for s in image_size)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    uv = uv[np.isfinite(uv).all(1)]
    if len(uv) == 0:
        return 0, 0, 0, 0
    x0 = int(np.clip(np.floor(uv[:, 0].min()) - margin, 0, W))
    x1 = int(np.clip(np.ceil(uv[:, 0].max()) + 1 + margin, 0, W))
    y0 = int(np.clip(np.floor(uv[:, 1].min()) - margin, 0, H))
    y1 = int(np.clip(np.ceil(uv[:, 1].max()) + 1 + margin, 0, H))
    return x0, y0, max(x0, x1), max(y0, y1)


def rasterize(
    uv: np.ndarray, depth: np.ndarray, faces: np.ndarray, window: tuple[int, int, int, int], *, near: float = 0.05
) -> Raster:
    """Z-buffer a triangle mesh already projected into the image.

    Parameters
    ----------
    uv : (V, 2) float — vertex pixel coordinates (pixel centres at integers).
    depth : (V,) float — vertex depths, metres (third row of ``P2 @ [X, 1]``).
    faces : (F, 3) int — vertex indices of each triangle.
    window : (x0, y0, x1, y1) int — the pixels to fill, end exclusive.
    near : triangles with a vertex nearer than this (metres) are dropped (no near-plane clipping:
        the cars augkit textures lie metres in front of the camera).

    Returns
    -------
    :class:`Raster` over ``window``; ties (equal depth) go to the lower face index.
    """
    uv = np.asarray(uv, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if uv.ndim != 2 or uv.shape[1] != 2 or depth.shape != (len(uv),):
        raise ValueError(f"uv must be (V, 2) and depth (V,), got {uv.shape} and {depth.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got {faces.shape}")
    x0, y0, x1, y1 = (int(v) for v in window)
    w, h = max(x1 - x0, 0), max(y1 - y0, 0)
    zbuf = np.full(h * w, np.inf)
    fbuf = np.full(h * w, -1, dtype=np.int64)
    bbuf = np.zeros((h * w, 3))
    if w == 0 or h == 0 or len(faces) == 0:
        return Raster(x0, y0, zbuf.reshape(h, w), fbuf.reshape(h, w), bbuf.reshape(h, w, 3))

    t_uv = uv[faces]  # (F, 3, 2)
    t_z = depth[faces]  # (F, 3)
    a, b, c = t_uv[:, 0], t_uv[:, 1], t_uv[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ok = np.isfinite(t_uv).all((1, 2)) & np.isfinite(t_z).all(1) & (t_z > near).all(1) & (np.abs(area) > 1e-12)
    lo = np.where(ok[:, None], np.ceil(t_uv.min(1)), 0).astype(np.int64)
    hi = np.where(ok[:, None], np.floor(t_uv.max(1)), -1).astype(np.int64)
    lo[:, 0] = np.maximum(lo[:, 0], x0)
    lo[:, 1] = np.maximum(lo[:, 1], y0)
    hi[:, 0] = np.minimum(hi[:, 0], x1 - 1)
    hi[:, 1] = np.minimum(hi[:, 1], y1 - 1)
    bw = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    bh = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    n = bw * bh
    idx = np.flatnonzero(ok & (n > 0))
    if len(idx) == 0:
        return Raster(x0, y0, zbuf.reshape(h, w), fbuf.reshape(h, w), bbuf.reshape(h, w, 3))

    # Batches of whole triangles, each with at most _BATCH candidate pixels (a huge
    # triangle gets a batch of its own).
    csum = np.cumsum(n[idx])
    starts = [0]
    while starts[-1] < len(idx):
        base = csum[starts[-1] - 1] if starts[-1] > 0 else 0
        stop = int(np.searchsorted(csum, base + _BATCH, side="right"))
        starts.append(max(stop, starts[-1] + 1))
    fbuf[:] = _NO_FACE
    for s, e in zip(starts[:-1], starts[1:]):
        f = idx[s:e]
        nf = n[f]
        fid = np.repeat(f, nf)
        off = np.arange(nf.sum()) - np.repeat(np.cumsum(nf) - nf, nf)
        px = lo[fid, 0] + off % bw[fid]
        py = lo[fid, 1] + off // bw[fid]
        A, B, C = a[fid], b[fid], c[fid]
        inv_area = 1.0 / area[fid]
        w0 = ((B[:, 0] - px) * (C[:, 1] - py) - (B[:, 1] - py) * (C[:, 0] - px)) * inv_area
        w1 = ((C[:, 0] - px) * (A[:, 1] - py) - (C[:, 1] - py) * (A[:, 0] - px)) * inv_area
        w2 = 1.0 - w0 - w1
        eps = -1e-9
        inside = (w0 >= eps) & (w1 >= eps) & (w2 >= eps)
        if not inside.any():
            continue
        fid, px, py = fid[inside], px[inside], py[inside]
        wts = np.stack([w0[inside], w1[inside], w2[inside]], 1)
        q = wts / t_z[fid]  # perspective correction: 1 / depth is linear in the image
        inv_z = q.sum(1)
        z = 1.0 / inv_z
        pix = (py - y0) * w + (px - x0)
        # Nearest per pixel by an unbuffered minimum (far cheaper than sorting the candidates),
        # then among the candidates at that depth the lowest face index.
        old = zbuf[pix]
        np.minimum.at(zbuf, pix, z)
        new = zbuf[pix]
        fbuf[pix[new < old]] = _NO_FACE
        win = z == new
        np.minimum.at(fbuf, pix[win], fid[win])
        sel = win & (fbuf[pix] == fid)
        bbuf[pix[sel]] = q[sel] / inv_z[sel, None]
    fbuf[fbuf == _NO_FACE] = -1
    return Raster(x0, y0, zbuf.reshape(h, w), fbuf.reshape(h, w), bbuf.reshape(h, w, 3))


def sample_bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``image`` (H, W, C) at continuous pixel coordinates ``xy`` (N, 2) -> (N, C) float64.

    Pixel centres at integers; coordinates are clamped to the image (edge texels repeat).
    """
    img = np.asarray(image)
    H, W = img.shape[:2]
    x = np.clip(np.asarray(xy[:, 0], dtype=np.float64), 0, W - 1)
    y = np.clip(np.asarray(xy[:, 1], dtype=np.float64), 0, H - 1)
    xi = np.minimum(np.floor(x).astype(np.int64), W - 2) if W > 1 else np.zeros(len(x), np.int64)
    yi = np.minimum(np.floor(y).astype(np.int64), H - 2) if H > 1 else np.zeros(len(y), np.int64)
    fx = (x - xi)[:, None] if W > 1 else np.zeros((len(x), 1))
    fy = (y - yi)[:, None] if H > 1 else np.zeros((len(y), 1))
    x1 = np.minimum(xi + 1, W - 1)
    y1 = np.minimum(yi + 1, H - 1)
    im = img.reshape(H, W, -1).astype(np.float64)
    top = im[yi, xi] * (1 - fx) + im[yi, x1] * fx
    bot = im[y1, xi] * (1 - fx) + im[y1, x1] * fx
    return top * (1 - fy) + bot * fy
