"""The renderer against the geometry: KITTI label boxes rendered as meshes must cover their
projected 2D box to a pixel and give the exact depth of the surface under each pixel centre."""

import numpy as np
import pytest

from augkit.geometry import backproject, box_to_corners, corners_to_box2d, yaw_to_matrix
from tests.conftest import FRAMES
from tests.render.conftest import box_mesh

pytestmark = pytest.mark.render


def _cars(frames):
    for fid in FRAMES:
        f = frames[fid]
        for k in np.nonzero(f.labels.type != "DontCare")[0]:
            yield f, f.labels.boxes[k]


def _ray_box_depth(uv, box, P2):
    """Naive reference: depth (third row of P2 X) of the first hit of each pixel ray with the box, NaN on a miss."""
    X1 = backproject(uv, np.ones(len(uv)), P2)
    X2 = backproject(uv, np.full(len(uv), 2.0), P2)
    R = yaw_to_matrix(box[6])
    o = (X1 - box[:3]) @ R  # object frame (R^T x)
    d = (X2 - X1) @ R
    h, w, l = box[3:6]
    lo, hi = np.array([-l / 2, -h, -w / 2]), np.array([l / 2, 0.0, w / 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tn = np.nanmax(np.minimum(t1, t2), 1)
    tf = np.nanmin(np.maximum(t1, t2), 1)
    hit = (tn <= tf) & (tf > 0)
    X = X1 + tn[:, None] * (X2 - X1)
    z = X @ P2[2, :3] + P2[2, 3]
    return np.where(hit, z, np.nan)


def test_box_covers_projected_box_to_a_pixel(renderer, frames):
    n = 0
    for f, box in _cars(frames):
        renderer.resize(*f.image_size)
        L = renderer.render([(box_mesh(box), _T(box))], f.calib.P2)
        ys, xs = np.nonzero(L.instance == 1)
        b2d, _ = corners_to_box2d(box_to_corners(box), f.calib.P2, f.image_size)
        if np.isnan(b2d).any():
            assert len(xs) == 0
            continue
        # A pixel is drawn when its centre is inside: first column ceil(x1), last floor(x2).
        got = np.array([xs.min(), ys.min(), xs.max(), ys.max()])
        want = np.array([np.ceil(b2d[0]), np.ceil(b2d[1]), np.floor(b2d[2]), np.floor(b2d[3])])
        assert np.abs(got - want).max() <= 1, (f.frame_id, box, got, b2d)
        assert (L.depth > 0).sum() == len(xs)
        n += 1
    assert n >= 12


def _T(box):
    from augkit.render import T_from_box

    return T_from_box(box)


def test_depth_is_third_row_of_P2(renderer, frames):
    for f, box in list(_cars(frames))[:12]:
        renderer.resize(*f.image_size)
        L = renderer.render([(box_mesh(box), _T(box))], f.calib.P2)
        ys, xs = np.nonzero(L.instance == 1)
        ref = _ray_box_depth(np.stack([xs, ys], 1).astype(np.float64), box, f.calib.P2)
        ok = ~np.isnan(ref)
        assert ok.mean() > 0.99  # a few pixels exactly on an edge may miss the naive slab test
        err = np.abs(L.depth[ys, xs][ok] - ref[ok])
        # 24-bit depth buffer: z^2 / (znear 2^24) is 0.2 mm at 40 m.
        assert err.max() < 1e-3 + 2e-7 * ref[ok].max() ** 2, (f.frame_id, err.max())


def test_crop_window_changes_no_pixel(renderer, frames):
    f = frames["000008"]
    renderer.resize(*f.image_size)
    items = [(box_mesh(b, (30 * i, 90, 200)), _T(b)) for i, b in enumerate(f.labels.boxes[3:6])]
    a = renderer.render(items, f.calib.P2)
    renderer._use_crop = False
    try:
        b = renderer.render(items, f.calib.P2)
    finally:
        renderer._use_crop = True
    assert a.instance.any()
    np.testing.assert_array_equal(a.instance, b.instance)
    # Another projection matrix rounds the 24-bit depth buffer differently (< 0.5 mm).
    np.testing.assert_allclose(a.depth, b.depth, rtol=0, atol=5e-4)
    np.testing.assert_array_equal(a.color, b.color)


def test_nearer_object_wins_and_instances_are_item_indices(renderer, frames):
    f = frames["000001"]
    renderer.resize(*f.image_size)
    far = np.array([0.0, 1.6, 20.0, 1.5, 1.6, 4.0, 0.0])
    near = np.array([0.5, 1.6, 12.0, 1.5, 1.6, 4.0, 0.3])
    L = renderer.render([(box_mesh(far), _T(far)), (box_mesh(near), _T(near))], f.calib.P2)
    assert set(np.unique(L.instance)) == {0, 1, 2}
    assert L.depth[L.instance == 2].max() < L.depth[L.instance == 1].min()
    # Everything drawn has depth, nothing else does.
    np.testing.assert_array_equal(L.depth > 0, L.instance > 0)


def test_texture_is_drawn_unlit(renderer, frames):
    """Lighting is baked into extracted textures: texels must come out as they are."""
    import trimesh
    from PIL import Image

    f = frames["000001"]
    renderer.resize(*f.image_size)
    box = np.array([0.0, 1.6, 15.0, 1.5, 1.6, 4.0, 0.0])
    m = box_mesh(box)
    tex = np.zeros((8, 8, 3), np.uint8)
    tex[:] = (137, 66, 23)
    m.visual = trimesh.visual.TextureVisuals(uv=np.full((len(m.vertices), 2), 0.5), image=Image.fromarray(tex))
    L = renderer.render([(m, _T(box))], f.calib.P2)
    px = L.color[L.instance == 1]
    assert len(px) > 1000
    assert np.abs(px.astype(int) - [137, 66, 23]).max() <= 1
    assert (L.color[L.instance == 0] == 0).all()


def test_nothing_to_draw_and_bad_input(renderer, frames):
    f = frames["000001"]
    renderer.resize(*f.image_size)
    L = renderer.render([], f.calib.P2)
    assert L.color.shape == (f.image_size[1], f.image_size[0], 3) and not L.instance.any()
    behind = np.array([0.0, 1.6, -10.0, 1.5, 1.6, 4.0, 0.0])
    assert not renderer.render([(box_mesh(behind), _T(behind))], f.calib.P2).instance.any()
    with pytest.raises(ValueError, match="P2 must be"):
        renderer.render([], np.eye(3))
    with pytest.raises(ValueError, match="T_cam_from_obj"):
        renderer.render([(box_mesh(behind), np.eye(3))], f.calib.P2)


def test_backend_is_offscreen():
    import os

    import augkit.render  # noqa: F401  (sets the platform)

    assert os.environ.get("PYOPENGL_PLATFORM") in ("egl", "osmesa")


def test_one_pass_instances_equal_two_pass_and_repeated_mesh(renderer, frames):
    """Instance ids in the alpha channel (one pass) give what a separate SEG pass gives; the
    same mesh twice in one render gets two ids."""
    f = frames["000008"]
    renderer.resize(*f.image_size)
    m = box_mesh(np.array([0, 0, 0, 1.5, 1.6, 4.0, 0.0]))
    boxes = [np.array([x, 1.7, z, 1.5, 1.6, 4.0, 0.4]) for x, z in ((-3.0, 15.0), (-1.0, 19.0), (2.0, 17.0))]
    items = [(m, _T(b)) for b in boxes]
    a = renderer.render(items, f.calib.P2)
    assert renderer.last_passes == 1
    renderer._one_pass = False
    try:
        b = renderer.render(items, f.calib.P2)
        assert renderer.last_passes == 2
    finally:
        renderer._one_pass = True
    assert set(np.unique(a.instance)) == {0, 1, 2, 3}
    np.testing.assert_array_equal(a.instance, b.instance)
    np.testing.assert_array_equal(a.color, b.color)
    np.testing.assert_array_equal(a.depth, b.depth)


def test_translucent_texture_takes_two_passes(renderer, frames):
    import trimesh
    from PIL import Image

    f = frames["000001"]
    renderer.resize(*f.image_size)
    box = np.array([0.0, 1.6, 15.0, 1.5, 1.6, 4.0, 0.0])
    m = box_mesh(box)
    tex = np.full((8, 8, 4), 200, np.uint8)
    tex[..., 3] = 128
    m.visual = trimesh.visual.TextureVisuals(uv=np.full((len(m.vertices), 2), 0.5), image=Image.fromarray(tex))
    L = renderer.render([(m, _T(box))], f.calib.P2)
    assert renderer.last_passes == 2 and set(np.unique(L.instance)) == {0, 1}


def _run_py(code, **env):
    import os
    import subprocess
    import sys

    from tests.conftest import REPO

    e = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    e.update(env)
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, env=e, capture_output=True, text=True, timeout=120)


def test_osmesa_fallback_draws_the_same_pixels(renderer, frames, tmp_path):
    """With EGL unusable (no device 99) the platform falls back to OSMesa, which draws what EGL draws."""
    import shutil

    if not __import__("ctypes.util").util.find_library("OSMesa"):
        pytest.skip("libOSMesa not installed")
    f = frames["000008"]
    box = f.labels.boxes[3]
    renderer.resize(*f.image_size)
    ref = renderer.render([(box_mesh(box), _T(box))], f.calib.P2)
    np.save(tmp_path / "box.npy", box)
    code = (
        "import numpy as np\n"
        "from augkit.render import Renderer, T_from_box, select_backend\n"
        "from augkit.kitti import load_frame\n"
        "from tests.render.conftest import box_mesh\n"
        "f = load_frame('data/kitti', '000008')\n"
        f"box = np.load({str(tmp_path / 'box.npy')!r})\n"
        "r = Renderer(*f.image_size)\n"
        "L = r.render([(box_mesh(box), T_from_box(box))], f.calib.P2)\n"
        f"np.save({str(tmp_path / 'inst.npy')!r}, L.instance); np.save({str(tmp_path / 'depth.npy')!r}, L.depth)\n"
        "print(select_backend(), r.backend)\n"
    )
    r = _run_py(code, EGL_DEVICE_ID="99")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["osmesa", "osmesa"]
    inst = np.load(tmp_path / "inst.npy")
    assert (inst != ref.instance).mean() < 1e-4  # two rasterisers may differ on exact-edge pixels
    both = (inst > 0) & (ref.instance > 0)
    assert np.abs(np.load(tmp_path / "depth.npy")[both] - ref.depth[both]).max() < 1e-3
    shutil.rmtree(tmp_path)


def test_no_backend_is_one_clear_error():
    code = (
        "import os\n"
        "import augkit.render.gl as g\n"
        "os.environ.pop('PYOPENGL_PLATFORM', None)  # chosen when augkit.render was imported\n"
        "g._egl_works = lambda: False\n"
        "g._osmesa_works = lambda: False\n"
        "from augkit.errors import MissingDependencyError\n"
        "try:\n"
        "    g.select_backend()\n"
        "except MissingDependencyError as e:\n"
        "    print(e)\n"
    )
    r = _run_py(code)
    assert r.returncode == 0 and "no offscreen OpenGL backend works" in r.stdout and "libosmesa6" in r.stdout, r.stderr


def _four_boxes():
    """Four box cars on 000008's road: dropping car 1 (far, in the middle) keeps the window."""
    boxes = [
        np.array([-6.0, 1.7, 15.0, 1.5, 1.6, 4.0, 0.3]),
        np.array([0.3, 2.2, 30.0, 1.5, 1.6, 4.0, 1.2]),
        np.array([6.0, 1.7, 15.0, 1.5, 1.6, 4.0, -0.4]),
        np.array([-5.0, 1.7, 11.0, 1.5, 1.6, 4.0, 0.0]),
    ]
    return [(box_mesh(b, (40 * i, 90, 200)), _T(b)) for i, b in enumerate(boxes)]


def test_subset_of_a_recent_render_is_cut_out_exactly(renderer, frames):
    """A render of some of the items of a recent render (a car dropped by an exact test) is
    cut out of it when no dropped car lies in a remaining car's box and the window is the
    same; either way the layers are those of a new render, to the bit."""
    f = frames["000008"]
    renderer.resize(*f.image_size)
    P2 = f.calib.P2
    items = _four_boxes()

    def fresh(sub):
        renderer._use_cache = False
        try:
            return renderer.render(sub, P2)
        finally:
            renderer._use_cache = True

    for sub, derived in (([0, 2, 3], True), ([0, 1, 2], False), ([1], False)):
        renderer.render(items, P2)
        n0 = renderer.n_derived
        got = renderer.render([items[k] for k in sub], P2)
        assert (renderer.n_derived > n0) == derived, sub
        want = fresh([items[k] for k in sub])
        assert got.window == want.window
        assert set(np.unique(got.instance)) == set(range(len(sub) + 1))
        np.testing.assert_array_equal(got.instance, want.instance)
        np.testing.assert_array_equal(got.color, want.color)
        np.testing.assert_array_equal(got.depth, want.depth)


def test_kept_layers_cannot_be_written_into(renderer, frames):
    """The layers a render returns are kept for later subset renders: a caller's write into
    them must fail loudly, not show up in the pixels of a later derived render."""
    f = frames["000008"]
    renderer.resize(*f.image_size)
    P2 = f.calib.P2
    items = _four_boxes()
    sub = [items[k] for k in (0, 2, 3)]  # the same window as all four (as in the test above)
    a = renderer.render(items, P2)
    for arr, v in ((a.color, 255), (a.depth, 1.0), (a.instance, 2)):
        with pytest.raises(ValueError, match="read-only"):
            arr[a.instance == 1] = v
    n0 = renderer.n_derived
    got = renderer.render(sub, P2)
    assert renderer.n_derived == n0 + 1  # cut out of a
    with pytest.raises(ValueError, match="read-only"):
        got.depth[:] = 0.0
    renderer._use_cache = False
    try:
        want = renderer.render(sub, P2)
    finally:
        renderer._use_cache = True
    want.color[:1] = want.color[:1]  # an uncached result stays the caller's to write
    np.testing.assert_array_equal(got.color, want.color)
    np.testing.assert_array_equal(got.depth, want.depth)
    np.testing.assert_array_equal(got.instance, want.instance)


def test_fast_read_back_equals_pyrenders(renderer, frames):
    """The renderer's depth read-back gives pyrender's own linearised depth, colour and
    instances to the bit."""
    f = frames["000002"]
    renderer.resize(*f.image_size)
    boxes = [np.array([-2.0, 1.7, 9.0, 1.5, 1.6, 4.0, 0.7]), np.array([1.0, 1.7, 30.0, 1.5, 1.6, 4.0, -1.0])]
    items = [(box_mesh(b, (60 * i, 90, 200)), _T(b)) for i, b in enumerate(boxes)]
    inner = renderer._offscreen._renderer
    if "_read_main_framebuffer" not in vars(inner):
        assert renderer.backend != "egl"  # EGL has framebuffers: the fast read-back is installed
        pytest.skip("no framebuffer read-back on this platform (OSMesa reads the window buffer)")
    renderer._use_cache = False
    try:
        a = renderer.render(items, f.calib.P2)
        fast = inner._read_main_framebuffer
        del inner._read_main_framebuffer  # pyrender's own method
        try:
            b = renderer.render(items, f.calib.P2)
        finally:
            inner._read_main_framebuffer = fast
    finally:
        renderer._use_cache = True
    assert (a.depth > 0).sum() > 1000 and a.depth.max() > 30
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.color, b.color)
    np.testing.assert_array_equal(a.instance, b.instance)


def test_fast_read_back_only_over_the_method_it_reproduces(renderer):
    """The replacement is installed over pyrender's own ``_read_main_framebuffer`` only when
    that method's source is the one it reproduces (pyrender 0.1.45 = pyrender2 0.2.2): a
    pyrender release whose read-back differs keeps its own. Planted bug caught: dropping the
    source-hash check from ``_install_fast_read`` (installed over the changed method)."""
    import hashlib
    import inspect

    from augkit.render import renderer as RM

    own = type(renderer._offscreen._renderer)._read_main_framebuffer
    if not renderer._offscreen._platform.supports_framebuffers():
        pytest.skip("no framebuffer read-back on this platform (OSMesa reads the window buffer)")
    # the hash names the installed pyrender's own method (pyrender / pyrender2 as installed)
    assert hashlib.sha256(inspect.getsource(own).encode()).hexdigest() == RM._PYRENDER_READ_BACK_SHA256
    off = renderer._offscreen
    inner = off._renderer
    cls = type(inner)
    fast = vars(inner).pop("_read_main_framebuffer")

    def _read_main_framebuffer(self, scene, flags):  # another release's read-back
        return own(self, scene, flags)

    try:
        cls._read_main_framebuffer = _read_main_framebuffer
        assert RM._install_fast_read(renderer._pyrender, off) is False
        assert "_read_main_framebuffer" not in vars(inner)
        cls._read_main_framebuffer = own
        assert RM._install_fast_read(renderer._pyrender, off) is True
        assert vars(inner)["_read_main_framebuffer"].__func__ is RM._read_main_framebuffer
    finally:
        cls._read_main_framebuffer = own
        inner._read_main_framebuffer = fast
