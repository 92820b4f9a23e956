"""Offscreen rendering of textured meshes with a KITTI camera: colour, metric depth, instances.

The world is the rectified camera-0 frame of KITTI (x right, y down, z forward; see
:mod:`augkit.geometry.conventions`); the camera is camera 2 as ``P2 = K [I | t2]`` describes
it. pyrender's camera looks down -z with +y up, so its pose is ``diag(1, -1, -1)`` placed at
camera 2's centre ``-t2``; OpenGL puts the centre of pixel ``i`` at ``i + 0.5`` while augkit
puts it at ``i``, so the principal point handed over is ``(cx + 0.5, cy + 0.5)``.

Exact labels: every buffer is rendered with **one sample per pixel**. pyrender's default 4x
multisampling resolves colour as an average over four samples but copies depth from one of
them, so edge pixels would get the colour of a mix and the depth (and instance) of a single
sample; at one sample per pixel colour, depth and instance describe the same surface point,
the one under the pixel centre. The soft edge a composite needs is added afterwards, in 2D
(:mod:`augkit.augment`), where it cannot touch the labels.

Speed: only the window covering the items' projected bounding boxes is rendered (the same
pixels as a full-frame render: same camera, shifted principal point), in **one pass**: flat
colour and depth, with the instance id ``k + 1`` written into the alpha channel (every
material is made OPAQUE, so alpha is written unblended). Meshes whose colours carry alpha
< 1, or more than 255 items, take a second, flat-colour segmentation pass instead.
"""

from __future__ import annotations

import contextlib
from collections import OrderedDict
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from augkit.errors import MissingDependencyError
from augkit.geometry import project, split_P, yaw_to_matrix
from augkit.render.gl import import_pyrender


class RenderItem(NamedTuple):
    """One object to draw.

    ``mesh`` : trimesh.Trimesh in its object frame, metres, with a texture
    (``TextureVisuals`` with UVs) or vertex / face colours; drawn unlit (its colours are
    shown as they are). ``T_cam_from_obj`` : (4, 4) float — object frame -> rectified
    camera-0 frame (for a KITTI label: ``[R_y(ry) | (x, y, z)]``).
    """

    mesh: object
    T_cam_from_obj: np.ndarray


@dataclass(frozen=True, eq=False)
class RenderLayers:
    """What one render returns; all (H, W) in the image's pixel grid.

    ``color`` : (H, W, 3) uint8 RGB of the objects (black where ``instance == 0``).
    ``depth`` : (H, W) float32 metres, the third row of ``P2 @ [X, 1]`` of the surface point
    under the pixel centre (z in camera 2's frame), 0 = background.
    ``instance`` : (H, W) int32, ``k + 1`` where item ``k`` is the front surface, 0 = none.
    """

    color: np.ndarray
    depth: np.ndarray
    instance: np.ndarray
    window: tuple = (slice(None), slice(None))
    """(rows, cols) slices of the rendered window: every pixel outside it is background."""

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool — any object."""
        return self.instance > 0


def T_from_box(box) -> np.ndarray:
    """(4, 4) ``T_cam_from_obj`` of a KITTI label box ``(x, y, z, h, w, l, ry)``.

    The object frame is the one of ``docs/pipeline_formats.md`` (x forward, y down, z left,
    origin at the bottom-face centre), so ``X_cam = R_y(ry) X_obj + (x, y, z)``.
    """
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (7,):
        raise ValueError(f"box must be (7,) as (x, y, z, h, w, l, ry), got {b.shape}")
    T = np.eye(4)
    T[:3, :3] = yaw_to_matrix(b[6])
    T[:3, 3] = b[:3]
    return T


def _split_P2(P2) -> tuple[np.ndarray, np.ndarray]:
    P2 = np.asarray(P2, dtype=np.float64)
    if P2.shape != (3, 4) or not np.isfinite(P2).all():
        raise ValueError(f"P2 must be a finite (3, 4) matrix, got shape {P2.shape}")
    K = P2[:, :3]
    if abs(K[0, 1]) > 1e-9 or abs(K[1, 0]) > 1e-9 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"P2 must be K [I | t] with K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got K = {K.tolist()}")
    return split_P(P2)


class Renderer:
    """An offscreen pyrender renderer of fixed size (one GL context; keep one per process).

    Parameters
    ----------
    width, height : image size in pixels.
    znear, zfar : clip range, metres. The depth buffer has 24 bits; the error of the metric
        depth read back grows as ``z^2 / (znear * 2^24)``: 0.4 mm at 60 m for ``znear = 0.5``
        (a KITTI depth PNG stores 1/256 m = 3.9 mm steps).

    Raises
    ------
    MissingDependencyError : no GL context can be made (names the backend tried).
    """

    #: pyrender meshes kept uploaded, keyed by the trimesh object they came from.
    CACHE_SIZE = 256
    #: Renders kept for ``_derive`` (each holds full-frame layers: ~5 MB at 1242 x 375).
    RECENT = 4

    def __init__(self, width: int, height: int, *, znear: float = 0.5, zfar: float = 300.0):
        if int(width) < 1 or int(height) < 1:
            raise ValueError(f"image size must be positive, got {width} x {height}")
        if not 0 < znear < zfar:
            raise ValueError(f"need 0 < znear < zfar, got {znear}, {zfar}")
        self._pyrender, self.backend = import_pyrender()
        pr = self._pyrender
        try:
            self._offscreen = pr.OffscreenRenderer(int(width), int(height))
        except Exception as e:  # GL raises many types (RuntimeError, AssertionError, GLError...)
            other = "osmesa" if self.backend == "egl" else "egl"
            raise MissingDependencyError(
                f"cannot create an offscreen OpenGL context with PYOPENGL_PLATFORM={self.backend} "
                f"({type(e).__name__}: {e}); try PYOPENGL_PLATFORM={other}"
            ) from e
        self.width, self.height = int(width), int(height)
        self.znear, self.zfar = float(znear), float(zfar)
        _install_fast_read(pr, self._offscreen)
        self._scene = pr.Scene(bg_color=np.zeros(4), ambient_light=np.ones(3))
        self._cam_node = None
        self._meshes: OrderedDict[tuple[int, int], tuple[object, object]] = OrderedDict()
        self.last_passes = 0
        self._use_crop = True  # tests switch it off to prove the window changes no pixel
        self._one_pass = True  # tests switch it off to compare with the two-pass (SEG) render
        #: The last renders (items, P2, size, window, layers): a render of a subset of one of
        #: them is cut out of it where that is exact (see ``_derive``); tests switch it off.
        self._recent: list = []
        self._use_cache = True
        self.n_derived = 0
        if not self._offscreen._platform.supports_framebuffers():
            # OSMesa: pyrender remakes the context whenever the viewport changes size and
            # reads back RGB only, so render the full frame in two passes.
            self._use_crop = self._one_pass = False

    # -- public ------------------------------------------------------------------------

    def resize(self, width: int, height: int) -> None:
        """Change the image size (KITTI images range from 1224 x 370 to 1242 x 376)."""
        self.width, self.height = int(width), int(height)

    def render(self, items: Sequence[RenderItem | tuple], P2) -> RenderLayers:
        """Render ``items`` seen by camera 2.

        Parameters
        ----------
        items : sequence of ``(mesh, T_cam_from_obj)`` (see :class:`RenderItem`).
        P2 : (3, 4) float64 — KITTI projection of the rectified frame into ``image_2``.

        Returns
        -------
        RenderLayers — colour, depth (m, 0 = background) and instance (k + 1) maps. The
        renderer keeps the last few results to cut later renders of a subset of their items
        out of them (``_derive``), so the arrays of a kept result are read-only (a write
        raises instead of changing a later render's pixels): copy them to write.
        """
        pr = self._pyrender
        K, t2 = _split_P2(P2)
        H, W = self.height, self.width
        color = np.zeros((H, W, 3), np.uint8)
        depth = np.zeros((H, W), np.float32)
        instance = np.zeros((H, W), np.int32)
        if not items:
            return RenderLayers(color, depth, instance)
        poses = []
        for k, item in enumerate(items):
            mesh, T = item
            T = np.asarray(T, dtype=np.float64)
            if T.shape != (4, 4) or not np.isfinite(T).all():
                raise ValueError(f"item {k}: T_cam_from_obj must be a finite (4, 4) matrix, got {T.shape}")
            poses.append(T)
        bounds = [self._item_bounds(mesh, T, P2) for (mesh, _), T in zip(items, poses)] if self._use_crop else None
        crop = self._crop(items, poses, P2, bounds)
        if crop is None:
            return RenderLayers(color, depth, instance, (slice(0, 0), slice(0, 0)))
        if self._use_cache and self._use_crop:
            hit = self._derive(items, poses, P2, bounds, crop)
            if hit is not None:
                return hit
        x0, y0, cw, ch = crop
        self._set_camera(K, t2, x0, y0)
        self._offscreen.viewport_width, self._offscreen.viewport_height = cw, ch
        slots: dict[int, int] = {}
        meshes = []
        for mesh, _ in items:
            slot = slots.get(id(mesh), 0)
            slots[id(mesh)] = slot + 1
            meshes.append(self._pyrender_mesh(mesh, slot))
        # One pass when every item's colours are opaque: the instance id k + 1 rides in the
        # alpha channel (alphaMode OPAQUE writes alpha unblended; k + 1 <= 255).
        one_pass = self._one_pass and len(items) <= 255 and all(ok for _, ok, _ in meshes)
        nodes = []
        try:
            for k, ((pm, _, node), T) in enumerate(zip(meshes, poses)):
                for prim in pm.primitives:
                    f = np.array(prim.material.baseColorFactor, dtype=np.float64)
                    f[3] = (k + 1) / 255.0 if one_pass else 1.0
                    prim.material.baseColorFactor = f
                self._scene.set_pose(node, T)
                pm.is_visible = True
                nodes.append(node)
            with _single_sample(pr):
                if one_pass:
                    rgba, d = self._offscreen.render(self._scene, pr.RenderFlags.FLAT | pr.RenderFlags.RGBA)
                    if rgba.shape[2] == 4:
                        c, inst = rgba[..., :3], rgba[..., 3].astype(np.int32)
                    else:  # platforms without framebuffers (OSMesa) read back RGB only
                        self._one_pass = one_pass = False
                        for n in nodes:
                            for prim in n.mesh.primitives:
                                f = np.array(prim.material.baseColorFactor, dtype=np.float64)
                                f[3] = 1.0
                                prim.material.baseColorFactor = f
                if not one_pass:
                    c, d = self._offscreen.render(self._scene, pr.RenderFlags.FLAT)
                    seg = {
                        n: np.array([(k + 1) & 255, ((k + 1) >> 8) & 255, ((k + 1) >> 16) & 255], np.uint8)
                        for k, n in enumerate(nodes)
                    }
                    s, _ = self._offscreen.render(self._scene, pr.RenderFlags.SEG, seg)
                    s = s.astype(np.int32)
                    inst = s[..., 0] | (s[..., 1] << 8) | (s[..., 2] << 16)
        finally:
            # Nodes stay in the scene, hidden: pyrender frees the GPU buffers and textures of
            # meshes that leave the scene and uploads them again when they come back.
            for n in nodes:
                n.mesh.is_visible = False
        c = np.where((inst > 0)[..., None], c, 0)
        color[y0 : y0 + ch, x0 : x0 + cw] = c
        depth[y0 : y0 + ch, x0 : x0 + cw] = d
        instance[y0 : y0 + ch, x0 : x0 + cw] = inst
        self.last_passes = 1 if one_pass else 2
        out = RenderLayers(color, depth, instance, (slice(y0, y0 + ch), slice(x0, x0 + cw)))
        if self._use_cache:
            self._remember(items, poses, P2, crop, out)
        return out

    def _item_bounds(self, mesh, T, P2):
        """Projected bounding box ``(lo, hi)`` (2,) px of one item's mesh bounds, ``"near"``
        when it reaches the near plane (its projection is unbounded) or None when it lies
        wholly beyond the far plane."""
        b = np.asarray(mesh.bounds, dtype=np.float64)
        corners = np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        # depth: the camera's z (P2 = K [I | t2], K's last row 0 0 1)
        uv, z = project(corners @ T[:3, :3].T + T[:3, 3], P2)
        if (z <= self.znear).any():
            return "near"
        if (z >= self.zfar).all():
            return None
        return uv.min(0), uv.max(0)

    def _crop(self, items, poses, P2, bounds=None):
        """Viewport ``(x0, y0, w, h)`` covering every item's projected bounding box, or None
        when nothing can be seen. Rendering only this window gives the same pixels as the
        full image (same camera, shifted principal point) at a fraction of the fill and
        read-back cost. Sizes are rounded up to 64 px so the framebuffer is rarely rebuilt.
        ``bounds``: the items' :meth:`_item_bounds` if the caller has them."""
        H, W = self.height, self.width
        if not self._use_crop:
            return 0, 0, W, H
        if bounds is None:
            bounds = [self._item_bounds(mesh, T, P2) for (mesh, _), T in zip(items, poses)]
        lo, hi = np.array([np.inf, np.inf]), np.array([-np.inf, -np.inf])
        for bd in bounds:
            if isinstance(bd, str):
                return 0, 0, W, H  # reaches the near plane: its projection is unbounded
            if bd is None:
                continue
            lo, hi = np.minimum(lo, bd[0]), np.maximum(hi, bd[1])
        if not np.isfinite(lo).all():
            return None
        x0, y0 = int(max(0, np.floor(lo[0]) - 1)), int(max(0, np.floor(lo[1]) - 1))
        x1, y1 = int(min(W, np.ceil(hi[0]) + 2)), int(min(H, np.ceil(hi[1]) + 2))
        if x1 <= x0 or y1 <= y0:
            return None
        cw, ch = min(W, -(-(x1 - x0) // 64) * 64), min(H, -(-(y1 - y0) // 64) * 64)
        return min(x0, W - cw), min(y0, H - ch), cw, ch

    def _derive(self, items, poses, P2, bounds, crop):
        """The layers of ``items`` cut out of a cached render of a superset of them, or None.

        Exact: where no dropped item was the front surface every pixel is the one a new
        render gives (each remaining item's fragments do not depend on the others; the
        remaining items are drawn in the same order); the dropped items' pixels become
        background, which is what a new render gives when none of them lies inside a
        remaining item's projected bounding box (else: None, render). Only renders whose
        window equals the cached one are derived: another window is another projection
        matrix, whose 24-bit depth rounds differently (< 0.5 mm), and the bytes must not
        depend on whether a layer was derived.
        """
        H, W = self.height, self.width
        P2 = np.asarray(P2, dtype=np.float64)
        for entry in reversed(self._recent):
            e_items, e_P2, e_size, e_crop, layers = entry
            if e_size != (W, H) or e_crop != crop or len(e_items) <= len(items) or not np.array_equal(e_P2, P2):
                continue
            keep, j = [], 0
            for (mesh, _), T in zip(items, poses):
                while j < len(e_items) and not (e_items[j][0] is mesh and np.array_equal(e_items[j][1], T)):
                    j += 1
                if j == len(e_items):
                    break
                keep.append(j)
                j += 1
            if len(keep) != len(items):
                continue
            win = layers.window
            inst = layers.instance[win]
            lut = np.zeros(len(e_items) + 1, np.int32)
            lut[np.array(keep) + 1] = np.arange(1, len(items) + 1, dtype=np.int32)
            new = lut[inst]
            dropped = (inst > 0) & (new == 0)
            if dropped.any():
                r0, c0 = win[0].start, win[1].start
                for bd in bounds:
                    if isinstance(bd, str):
                        return None
                    if bd is None:
                        continue
                    # the pixels a remaining item can cover (as _crop rounds its window)
                    x0, y0 = int(max(0, np.floor(bd[0][0]) - 1)) - c0, int(max(0, np.floor(bd[0][1]) - 1)) - r0
                    x1, y1 = int(min(W, np.ceil(bd[1][0]) + 2)) - c0, int(min(H, np.ceil(bd[1][1]) + 2)) - r0
                    if dropped[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)].any():
                        return None
            color = np.zeros((H, W, 3), np.uint8)
            depth = np.zeros((H, W), np.float32)
            instance = np.zeros((H, W), np.int32)
            on = new > 0
            instance[win] = new
            np.copyto(color[win], layers.color[win], where=on[..., None])
            np.copyto(depth[win], layers.depth[win], where=on)
            self.last_passes = 0
            self.n_derived += 1
            out = RenderLayers(color, depth, instance, win)
            self._remember(items, poses, P2, crop, out)
            return out
        return None

    def _remember(self, items, poses, P2, crop, layers) -> None:
        # A caller writing into the layers it got would change the pixels of later derived
        # renders: make them read-only (free, where a copy of the window would cost a copy a render).
        for a in (layers.color, layers.depth, layers.instance):
            a.flags.writeable = False
        self._recent.append(
            (
                [(mesh, T.copy()) for (mesh, _), T in zip(items, poses)],
                np.array(P2, dtype=np.float64),
                (self.width, self.height),
                crop,
                layers,
            )
        )
        del self._recent[: -self.RECENT]

    def close(self) -> None:
        """Free the GL context (also done when the process ends)."""
        if self._offscreen is not None:
            self._offscreen.delete()
            self._offscreen = None
            self._meshes.clear()
            self._recent.clear()

    def _close_quietly(self) -> None:
        try:
            self.close()
        except Exception:  # at exit: another context may already have terminated the display
            self._offscreen = None

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals -----------------------------------------------------------------------

    def _set_camera(self, K: np.ndarray, t2: np.ndarray, x0: int = 0, y0: int = 0) -> None:
        pr = self._pyrender
        cam = pr.IntrinsicsCamera(
            fx=K[0, 0], fy=K[1, 1], cx=K[0, 2] + 0.5 - x0, cy=K[1, 2] + 0.5 - y0, znear=self.znear, zfar=self.zfar
        )
        pose = np.diag([1.0, -1.0, -1.0, 1.0])
        pose[:3, 3] = -t2  # camera 2's centre in the rectified camera-0 frame
        if self._cam_node is not None:
            self._scene.remove_node(self._cam_node)
        self._cam_node = self._scene.add(cam, pose=pose)

    def _pyrender_mesh(self, mesh, slot: int = 0):
        """(pyrender mesh, opaque, hidden scene node) of a trimesh; ``slot`` > 0 gives another
        copy (the same mesh twice in one render needs two materials for two instance ids)."""
        key = (id(mesh), slot)
        hit = self._meshes.get(key)
        if hit is not None and hit[0] is mesh:
            self._meshes.move_to_end(key)
            return hit[1]
        if hit is not None:  # cannot happen while the cache holds the mesh; stay correct anyway
            self._scene.remove_node(self._meshes.pop(key)[1][2])
        if not hasattr(mesh, "faces") or not hasattr(mesh, "vertices"):
            raise TypeError(f"expected a trimesh.Trimesh, got {type(mesh).__name__}")
        pm = self._pyrender.Mesh.from_trimesh(mesh, smooth=False)
        opaque = True
        for prim in pm.primitives:
            mat = prim.material
            # A texture is shown as it is: its lighting is baked in. trimesh gives textured
            # OBJ materials a grey diffuse factor (0.4) that glTF would multiply in.
            if getattr(mat, "baseColorTexture", None) is not None:
                mat.baseColorFactor = np.ones(4)
                src = getattr(mat.baseColorTexture, "source", None)
                if src is not None and np.asarray(src).ndim == 3 and np.asarray(src).shape[2] == 4:
                    opaque &= (
                        bool((np.asarray(src)[..., 3] == 255).all()) if np.asarray(src).dtype == np.uint8 else False
                    )
            if prim.color_0 is not None and prim.color_0.shape[1] == 4:
                a = prim.color_0[:, 3]
                opaque &= bool((a >= (1.0 if a.dtype.kind == "f" else 255)).all())
            # Extracted meshes are open and their winding is not guaranteed: draw both sides.
            mat.doubleSided = True
            mat.alphaMode = "OPAQUE"
        pm.is_visible = False
        node = self._scene.add(pm)
        self._meshes[key] = (mesh, (pm, opaque, node))  # holding ``mesh`` keeps its id from being reused
        while len(self._meshes) > self.CACHE_SIZE:
            _, (_, (_, _, old)) = self._meshes.popitem(last=False)
            self._scene.remove_node(old)
        return pm, opaque, node


#: sha256 of the source of pyrender's ``Renderer._read_main_framebuffer`` that
#: :func:`_read_main_framebuffer` reproduces: pyrender 0.1.45's, unchanged in pyrender2 0.2.2.
_PYRENDER_READ_BACK_SHA256 = "92add49c6ec8af869cc517c2f08c225d84fe5fbeeb5dbbcc1547a7b2eddd33e8"


def _install_fast_read(pr, offscreen) -> bool:
    """Give this context's pyrender renderer a faster read-back: pyrender's
    ``_read_main_framebuffer`` linearises the depth with boolean-index copies;
    :func:`_read_main_framebuffer` does the same float32 arithmetic on every pixel and zeroes
    the background after (no copies), to the bit (tests compare).
    Only where pyrender's own method is the one it reproduces (its source hashes to
    ``_PYRENDER_READ_BACK_SHA256``: another pyrender release keeps its own read-back), on a
    framebuffer platform, not macOS (whose read-back also resizes). True if installed."""
    import hashlib
    import inspect
    import sys
    import types

    inner = getattr(offscreen, "_renderer", None)
    own = getattr(type(inner), "_read_main_framebuffer", None)
    if inner is None or own is None or sys.platform == "darwin" or not offscreen._platform.supports_framebuffers():
        return False
    try:
        sha = hashlib.sha256(inspect.getsource(own).encode()).hexdigest()
    except (OSError, TypeError):  # no source to compare (a frozen or compiled install)
        return False
    if sha != _PYRENDER_READ_BACK_SHA256:
        return False
    inner._read_main_framebuffer = types.MethodType(_read_main_framebuffer, inner)
    return True


def _read_main_framebuffer(self, scene, flags):
    """pyrender ``Renderer._read_main_framebuffer`` (0.1.45, the same in pyrender2 0.2.2) with
    the depth linearised in one vectorised expression: ``2 n f / (f + n - (2 z - 1)(f - n))``,
    the same float32 operations in the same order, then 0 where the buffer holds the clear
    value 1."""
    import pyrender.renderer as R

    width, height = self._main_fb_dims[0], self._main_fb_dims[1]
    R.glBindFramebuffer(R.GL_READ_FRAMEBUFFER, self._main_fb_ms)
    R.glBindFramebuffer(R.GL_DRAW_FRAMEBUFFER, self._main_fb)
    R.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, R.GL_COLOR_BUFFER_BIT, R.GL_LINEAR)
    R.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, R.GL_DEPTH_BUFFER_BIT, R.GL_NEAREST)
    R.glBindFramebuffer(R.GL_READ_FRAMEBUFFER, self._main_fb)
    buf = R.glReadPixels(0, 0, width, height, R.GL_DEPTH_COMPONENT, R.GL_FLOAT)
    z = np.frombuffer(buf, dtype=np.float32).reshape((height, width))[::-1]
    x = 2.0 * z - 1.0
    z_near = scene.main_camera_node.camera.znear
    z_far = scene.main_camera_node.camera.zfar
    if z_far is None:
        with np.errstate(divide="ignore"):
            depth_im = 2 * z_near / (1.0 - x)
    else:
        depth_im = (2.0 * z_near * z_far) / (z_far + z_near - x * (z_far - z_near))
    depth_im[z == 1.0] = 0.0
    if flags & R.RenderFlags.DEPTH_ONLY:
        return depth_im
    if flags & R.RenderFlags.RGBA:
        buf = R.glReadPixels(0, 0, width, height, R.GL_RGBA, R.GL_UNSIGNED_BYTE)
        color_im = np.frombuffer(buf, dtype=np.uint8).reshape((height, width, 4))
    else:
        buf = R.glReadPixels(0, 0, width, height, R.GL_RGB, R.GL_UNSIGNED_BYTE)
        color_im = np.frombuffer(buf, dtype=np.uint8).reshape((height, width, 3))
    return color_im[::-1], depth_im


@contextlib.contextmanager
def _single_sample(pr):
    """Make pyrender allocate its 'multisample' framebuffer with 0 samples (= one per pixel).

    pyrender hard-codes 4 samples in ``Renderer._configure_main_framebuffer`` and has no
    option for it; the framebuffer is (re)allocated on the first render and after a resize,
    which happens inside this context.
    """
    mod = pr.renderer
    orig = mod.glRenderbufferStorageMultisample
    mod.glRenderbufferStorageMultisample = lambda target, samples, fmt, w, h: orig(target, 0, fmt, w, h)
    try:
        yield
    finally:
        mod.glRenderbufferStorageMultisample = orig


_PROCESS_RENDERER: Renderer | None = None


def get_renderer(width: int, height: int) -> Renderer:
    """The process-wide renderer (created on first use, resized when the image size changes).

    One GL context per process: creating contexts is slow and leaks under some
    drivers; a worker process keeps this one for all its frames.
    """
    global _PROCESS_RENDERER
    if _PROCESS_RENDERER is None or _PROCESS_RENDERER._offscreen is None:
        import atexit

        _PROCESS_RENDERER = Renderer(width, height)
        # Free the context before the interpreter tears modules down (PyOpenGL otherwise
        # prints import errors from its finalisers at exit).
        atexit.register(_PROCESS_RENDERER._close_quietly)
    elif (_PROCESS_RENDERER.width, _PROCESS_RENDERER.height) != (int(width), int(height)):
        _PROCESS_RENDERER.resize(width, height)
    return _PROCESS_RENDERER
