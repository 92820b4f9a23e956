"""Known-answer tests of projective texturing: mirroring, the depth test, fill, the raster."""

import numpy as np
import pytest

from augkit.geometry import project
from augkit.texture import FILLED, MIRRORED, SEEN, TextureConfig, texture_mesh
from augkit.texture.raster import rasterize
from augkit.texture.texturing import face_normals, object_to_camera
from augkit.texture.visibility import box_depth, lidar_occluder_depth
from tests.texture.synthetic import P2, H, W, ellipsoid_car, face_texture_colour, render_scene, surface_colour


@pytest.fixture(scope="module")
def car():
    return ellipsoid_car()


# -- the raster ------------------------------------------------------------------------------


def _naive_raster(uv, d, faces, win):
    """Reference: every pixel centre against every triangle, nearest perspective-correct depth."""
    x0, y0, x1, y1 = win
    out = np.full((y1 - y0, x1 - x0), np.inf)
    for f in faces:
        a, b, c = uv[f]
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(area) < 1e-12:
            continue
        for r in range(y0, y1):
            for col in range(x0, x1):
                w0 = ((b[0] - col) * (c[1] - r) - (b[1] - r) * (c[0] - col)) / area
                w1 = ((c[0] - col) * (a[1] - r) - (c[1] - r) * (a[0] - col)) / area
                w2 = 1 - w0 - w1
                if min(w0, w1, w2) >= -1e-9:
                    z = 1.0 / (w0 / d[f[0]] + w1 / d[f[1]] + w2 / d[f[2]])
                    out[r - y0, col - x0] = min(out[r - y0, col - x0], z)
    return out


def test_raster_matches_naive_reference_and_plane_depth():
    rng = np.random.default_rng(0)
    # A tilted plane z = 10 + 0.2 x in the camera frame, as two triangles, plus random small triangles.
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    quad[:, 2] = 10 + 0.2 * quad[:, 0]
    pts = np.concatenate([quad, rng.uniform([-1, -1, 8], [1, 1, 12], (30, 3))])
    faces = np.concatenate([[[0, 1, 2], [0, 2, 3]], 4 + np.arange(30).reshape(10, 3)])
    uv, d = project(pts, P2)
    win = (int(uv[:, 0].min()) - 2, int(uv[:, 1].min()) - 2, int(uv[:, 0].max()) + 3, int(uv[:, 1].max()) + 3)
    ras = rasterize(uv, d, faces, win)
    ref = _naive_raster(uv, d, faces, win)
    assert np.array_equal(np.isfinite(ras.depth), np.isfinite(ref))
    fin = np.isfinite(ref)
    assert np.abs(ras.depth[fin] - ref[fin]).max() < 1e-9
    # Pixels on the plane only: depth equals the ray-plane intersection (the third row of P2).
    only_plane = np.isin(ras.face, [0, 1])
    rr, cc = np.nonzero(only_plane)
    u, v = cc + win[0], rr + win[1]
    K, t = P2[:, :3], P2[:, 3]
    # X = K^-1 (d [u, v, 1] - t): z(X) = 10 + 0.2 x(X) is linear in d; solve per pixel.
    Ki = np.linalg.inv(K)
    ray = Ki @ np.stack([u, v, np.ones_like(u)]).astype(float)
    off = Ki @ t
    # X = d * ray - off; plane: X_z - 0.2 X_x = 10
    dd = (10 + off[2] - 0.2 * off[0]) / (ray[2] - 0.2 * ray[0])
    assert np.abs(ras.depth[only_plane] - dd).max() < 1e-9


# -- mirroring ---------------------------------------------------------------------------------


def test_mirroring_copies_the_seen_side_onto_the_hidden_side(car):
    V, F = car
    # ry = pi: the car's left (+z) side faces the camera, its right side is hidden.
    box = np.array([1.0, 1.6, 9.0, 1.5, 1.7, 4.0, np.pi])
    img = render_scene(V, F, box)
    tm = texture_mesh(V, F, box, img, P2)
    n = face_normals(V, F)
    c = V[F].mean(1)
    left = n[:, 2] > 0.6
    right = n[:, 2] < -0.6
    assert (tm.face_source[left] == SEEN).mean() > 0.9
    assert (tm.face_source[right] == MIRRORED).mean() > 0.9
    col = face_texture_colour(tm)
    mir = right & (tm.face_source == MIRRORED)
    # Under the swap z -> -z the hidden side shows what the seen side showed ...
    err_swap = np.abs(col[mir] - surface_colour(c[mir] * [1, 1, -1])).mean()
    # ... and not its own (blue) colour, which no pixel of the image shows.
    err_own = np.abs(col[mir] - surface_colour(c[mir])).mean()
    assert err_swap < 6.0, err_swap
    assert err_own > 60.0, err_own
    # The seen side reproduces itself.
    seen = left & (tm.face_source == SEEN)
    assert np.abs(col[seen] - surface_colour(c[seen])).mean() < 4.0
    cov = tm.coverage
    assert abs(sum(cov.values()) - 1) < 1e-9 and cov["mirrored"] > 0.2 and cov["seen"] > 0.3


def test_mirrored_side_rendered_in_place_of_the_seen_side_reproduces_the_image(car):
    """Swap the car's sides (z -> -z) and draw it at the source pose: the hidden side, now
    facing the camera, must look like the image did (the same pixels, through the mirror)."""
    from augkit.texture.cpu_render import render_textured

    V, F = car
    box = np.array([1.0, 1.6, 9.0, 1.5, 1.7, 4.0, np.pi])
    img = render_scene(V, F, box)
    tm = texture_mesh(V, F, box, img, P2)
    swapped = tm.vertices * [1, 1, -1]
    rgb, ras = render_textured(swapped, tm.faces[:, ::-1], tm.uv, tm.texture, box, P2, (W, H))
    x0, y0, x1, y1 = ras.window
    from_mirror = ras.mask & (tm.face_source[np.maximum(ras.face, 0)] == MIRRORED)
    assert from_mirror.sum() > 0.7 * ras.mask.sum()
    diff = rgb[from_mirror].astype(float) - img[y0:y1, x0:x1][from_mirror]
    psnr = 10 * np.log10(255**2 / np.mean(diff**2))
    assert psnr > 40.0, psnr  # 93 dB here: the mirror maps each hidden point onto its twin pixel


# -- the depth test ------------------------------------------------------------------------------


def _green(col):
    return (col[:, 1] > 200) & (col[:, 0] < 60) & (col[:, 2] < 60)


@pytest.fixture(scope="module")
def occluded_scene(car):
    V, F = car
    box = np.array([0.5, 1.6, 14.0, 1.5, 1.7, 4.0, np.pi])
    # A labelled 'pedestrian' box 3 m in front of the car, hiding part of its side.
    occ_box = np.array([0.2, 1.6, 11.0, 1.8, 0.6, 0.6, 0.0])
    img = render_scene(V, F, box, occluder_box=occ_box)
    return V, F, box, occ_box, img


def test_depth_test_keeps_occluder_colours_out(occluded_scene):
    V, F, box, occ_box, img = occluded_scene
    assert (img == (0, 255, 0)).all(2).sum() > 2000  # the occluder really covers part of the car
    occ = np.full((H, W), np.inf)
    r = box_depth(occ_box, P2, (W, H))
    x0, y0, x1, y1 = r.window
    occ[y0:y1, x0:x1] = r.depth
    tm = texture_mesh(V, F, box, img, P2, occluder_depth=occ)
    col = face_texture_colour(tm)
    assert not _green(col).any(), int(_green(col).sum())
    # Faces behind the occluder are not 'seen'; their mirror images face away from the camera,
    # so they are filled (from the visible neighbours: no green there either).
    c_cam = object_to_camera(V[F].mean(1), box)
    uv, _ = project(c_cam, P2)
    behind = np.isfinite(
        occ[np.clip(np.rint(uv[:, 1]).astype(int), 0, H - 1), np.clip(np.rint(uv[:, 0]).astype(int), 0, W - 1)]
    )
    n_cam = face_normals(V, F) @ np.array([[-1, 0, 0], [0, 1, 0], [0, 0, -1.0]]).T
    facing = n_cam[:, 2] < -0.3
    hidden = behind & facing
    assert hidden.sum() > 100
    assert (tm.face_source[hidden] != SEEN).all()
    assert (tm.face_source[hidden] == FILLED).mean() > 0.9


def test_depth_test_control_without_occluder_takes_green(occluded_scene):
    # The same scene without telling texture_mesh about the occluder: it paints green (so the
    # test above can fail).
    V, F, box, _, img = occluded_scene
    tm = texture_mesh(V, F, box, img, P2)
    assert _green(face_texture_colour(tm)).sum() > 100


def test_lidar_occluder_points_work_like_the_box(occluded_scene):
    V, F, box, occ_box, img = occluded_scene
    # 'LIDAR' returns on the occluder's camera-facing face, every 2 cm, plus returns on the car
    # itself and on the road, which must not count as occluders.
    x, y, z, h, w, l, _ = occ_box
    gx, gy = np.meshgrid(np.arange(x - l / 2, x + l / 2, 0.02), np.arange(y - h, y, 0.02))
    pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z - w / 2)], 1)
    own = object_to_camera(V[::3], box)
    road = np.stack([np.linspace(-3, 3, 200), np.full(200, 1.62), np.linspace(8, 20, 200)], 1)
    occ = lidar_occluder_depth(np.concatenate([pts, own, road]), box, P2, (W, H))
    tm = texture_mesh(V, F, box, img, P2, occluder_depth=occ)
    assert not _green(face_texture_colour(tm)).any()
    # The car's own points did not hide it: it sees about what the occluder's box lets it see.
    occ_b = np.full((H, W), np.inf)
    r = box_depth(occ_box, P2, (W, H))
    occ_b[r.window[1] : r.window[3], r.window[0] : r.window[2]] = r.depth
    seen_box = texture_mesh(V, F, box, img, P2, occluder_depth=occ_b).coverage["seen"]
    assert tm.coverage["seen"] > 0.85 * seen_box > 0.1


# -- fill ------------------------------------------------------------------------------------------


def test_fill_is_never_black_and_counted(car):
    V, F = car
    box = np.array([1.0, 1.6, 9.0, 1.5, 1.7, 4.0, np.pi])
    img = render_scene(V, F, box)
    tm = texture_mesh(V, F, box, img, P2)
    filled = tm.face_source == FILLED
    assert filled.any()
    col = face_texture_colour(tm)
    assert (col[filled].max(1) > 20).all()
    # The fill is smooth: neighbouring filled faces differ little.
    from augkit.texture.texturing import face_adjacency

    adj = face_adjacency(F).tocoo()
    both = filled[adj.row] & filled[adj.col]
    assert np.abs(col[adj.row[both]] - col[adj.col[both]]).max(1).mean() < 8.0
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    assert tm.coverage["filled"] == pytest.approx(area[filled].sum() / area.sum())


def test_fully_hidden_car_takes_the_neutral_colour(car):
    V, F = car
    box = np.array([1.0, 1.6, 9.0, 1.5, 1.7, 4.0, np.pi])
    img = render_scene(V, F, box)
    occ = np.full((H, W), 1.0)  # a wall 1 m in front of the camera
    cfg = TextureConfig(neutral_rgb=(100, 101, 102))
    tm = texture_mesh(V, F, box, img, P2, occluder_depth=occ, cfg=cfg)
    assert (tm.face_source == FILLED).all() and tm.coverage["filled"] == pytest.approx(1.0)
    assert np.allclose(face_texture_colour(tm), [100, 101, 102])


def test_bad_arguments():
    V, F = ellipsoid_car(1)
    box = np.array([1.0, 1.6, 9.0, 1.5, 1.7, 4.0, 0.0])
    img = np.zeros((H, W, 3), np.uint8)
    with pytest.raises(ValueError, match="faces"):
        texture_mesh(V, F + 1000, box, img, P2)
    with pytest.raises(ValueError, match="image"):
        texture_mesh(V, F, box, img[..., 0], P2)
    with pytest.raises(ValueError, match="occluder_depth"):
        texture_mesh(V, F, box, img, P2, occluder_depth=np.zeros((10, 10)))
    with pytest.raises(ValueError, match="min_cos"):
        TextureConfig(min_cos=2.0)


def test_front_face_culling_keeps_the_nearest_surface(car):
    from augkit.texture.visibility import mesh_depth

    V, F = car
    for ry in (0.0, 1.0, 2.5, -2.0):
        v_cam = object_to_camera(V, np.array([-2.0, 1.6, 7.0, 1.5, 1.7, 4.0, ry]))
        a = mesh_depth(v_cam, F, P2, (W, H))
        b = mesh_depth(v_cam, F, P2, (W, H), closed_outward=True)
        assert a.window == b.window and np.array_equal(a.depth, b.depth)


def test_visible_mask_limits_what_is_seen(car):
    V, F = car
    box = np.array([1.0, 1.6, 9.0, 1.5, 1.7, 4.0, np.pi])
    img = render_scene(V, F, box)
    full = texture_mesh(V, F, box, img, P2)
    # An instance mask holding only the left half (in the image) of the car.
    uv, _ = project(object_to_camera(V, box), P2)
    mid = np.median(uv[:, 0])
    mask = np.zeros((H, W), bool)
    mask[:, : int(mid)] = True
    tm = texture_mesh(V, F, box, img, P2, visible_mask=mask)
    c_uv, _ = project(object_to_camera(V[F].mean(1), box), P2)
    seen = tm.face_source == SEEN
    assert seen.any() and (c_uv[seen, 0] < mid + 0.5).all()
    assert tm.coverage["seen"] < 0.7 * full.coverage["seen"]
    with pytest.raises(ValueError, match="visible_mask"):
        texture_mesh(V, F, box, img, P2, visible_mask=mask[:10])


def test_rim_pixels_go_last_when_asked_legacy(car):
    # rim_px belongs to the legacy selection (the clean one never uses outline pixels).
    V, F = car
    # A three-quarter view: the outline of the visible end has its mirror image inside the view.
    box = np.array([0.5, 1.6, 9.0, 1.5, 1.7, 4.0, 0.8])
    img = render_scene(V, F, box)
    base = texture_mesh(V, F, box, img, P2, cfg=TextureConfig.legacy())
    rim = texture_mesh(V, F, box, img, P2, cfg=TextureConfig.legacy(rim_px=2))
    # Outline triangles are mirrored from inner pixels instead; nothing becomes filled.
    assert rim.coverage["seen"] < base.coverage["seen"] - 0.003
    assert rim.coverage["filled"] == pytest.approx(base.coverage["filled"])
    moved = (base.face_source == SEEN) & (rim.face_source != SEEN)
    assert (rim.face_source[moved] == MIRRORED).all()
