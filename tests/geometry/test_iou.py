import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from augkit.geometry import bev_iou, bev_iou_pairs, box3d_iou, box_to_corners, iou_2d
from augkit.geometry.iou import bev_polygons

shapely = pytest.importorskip("shapely")
from shapely.geometry import Polygon  # noqa: E402


def naive_bev_iou(a, b):
    """Reference: shapely polygon clipping, one pair at a time."""
    pa, pb = Polygon(bev_polygons(a[None])[0]), Polygon(bev_polygons(b[None])[0])
    inter = pa.intersection(pb).area
    return inter / (pa.area + pb.area - inter)


def naive_3d_iou(a, b):
    pa, pb = Polygon(bev_polygons(a[None])[0]), Polygon(bev_polygons(b[None])[0])
    ov = max(0.0, min(a[1], b[1]) - max(a[1] - a[3], b[1] - b[3]))
    inter = pa.intersection(pb).area * ov
    return inter / (pa.area * a[3] + pb.area * b[3] - inter)


box = st.tuples(
    st.floats(-5, 5),
    st.floats(0, 3),
    st.floats(5, 15),
    st.floats(0.5, 3),
    st.floats(0.5, 3),
    st.floats(0.5, 6),
    st.floats(-np.pi, np.pi),
).map(np.array)


def test_known_answers():
    a = np.array([[0, 0, 0, 1, 2, 4, 0.0]])
    assert bev_iou(a, np.array([[1, 0, 0, 1, 2, 4, 0.0]]))[0, 0] == pytest.approx(6 / 10, abs=1e-12)
    assert bev_iou(a, np.array([[0, 0, 0, 1, 2, 4, np.pi / 2]]))[0, 0] == pytest.approx(4 / 12, abs=1e-12)
    assert bev_iou(a, np.array([[10, 0, 0, 1, 2, 4, 0.0]]))[0, 0] == 0.0
    # 3D: same footprint, half the height overlapping
    assert box3d_iou(a, np.array([[0, 0.5, 0, 1, 2, 4, 0.0]]))[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    # a 45-degree square inside a square: inscribed diamond area 2 of 4 (no vertices on edges)
    s = np.array([[0, 0, 0, 1, 2, 2, 0.0]])
    d = np.array([[0, 0, 0, 1, np.sqrt(2), np.sqrt(2), np.pi / 4]])
    assert bev_iou(s, d)[0, 0] == pytest.approx(2 / 4, abs=1e-12)
    assert iou_2d([[0, 0, 10, 10]], [[5, 0, 15, 10]])[0, 0] == pytest.approx(1 / 3)


def test_identical_is_exactly_one(frames):
    boxes = np.concatenate([f.labels.select(f.labels.type != "DontCare").boxes for f in frames.values()])
    for fn in (bev_iou, box3d_iou):
        m = fn(boxes, boxes)
        assert (np.diag(m) == 1.0).all()
    assert (
        np.diag(
            iou_2d(
                np.concatenate([f.labels.bbox for f in frames.values()]),
                np.concatenate([f.labels.bbox for f in frames.values()]),
            )
        )
        == 1.0
    ).all()


#: The clipper keeps a vertex up to 1e-9 (edge length + 1) m outside an edge (iou._clip), at most
#: 7e-9 m for these boxes: an area error of up to perimeter x 7e-9 < 2e-7 m2 over a union of at
#: least 0.25 m2, so IoU may differ from shapely's by up to ~1e-6 (seen: 1.1e-9, a 1e-9 rad turn).
IOU_TOL = 1e-6


@settings(max_examples=300, deadline=None)
@given(box, box)
@example(np.array([0.0, 0, 5, 1, 1, 1, 0]), np.array([0.0, 0, 5, 1, 1, 1, 1e-9]))
def test_matches_shapely(a, b):
    assert bev_iou(a[None], b[None])[0, 0] == pytest.approx(naive_bev_iou(a, b), abs=IOU_TOL)
    assert box3d_iou(a[None], b[None])[0, 0] == pytest.approx(naive_3d_iou(a, b), abs=IOU_TOL)


@settings(max_examples=200, deadline=None)
@given(box, box)
def test_symmetric_and_bounded(a, b):
    ab, ba = bev_iou(a[None], b[None])[0, 0], bev_iou(b[None], a[None])[0, 0]
    assert 0.0 <= ab <= 1.0
    assert ab == pytest.approx(ba, abs=1e-12)
    assert bev_iou(a[None], a[None])[0, 0] == 1.0


def test_vectorised_matrix_equals_pairs():
    rng = np.random.default_rng(0)
    a = np.column_stack(
        [
            rng.uniform(-4, 4, 30),
            rng.uniform(1, 2, 30),
            rng.uniform(5, 12, 30),
            rng.uniform(1, 2, 30),
            rng.uniform(1, 2, 30),
            rng.uniform(3, 5, 30),
            rng.uniform(-3, 3, 30),
        ]
    )
    b = a[::-1] + rng.normal(0, 0.5, a.shape)
    m = bev_iou(a, b)
    i, j = np.meshgrid(np.arange(30), np.arange(30), indexing="ij")
    np.testing.assert_allclose(m.ravel(), bev_iou_pairs(a[i.ravel()], b[j.ravel()]), atol=1e-12)
    assert m.shape == (30, 30) and (m > 0).sum() > 30
    # BEV polygons are counter-clockwise and carry l * w
    p = bev_polygons(a)
    x, z = p[..., 0], p[..., 1]
    area = 0.5 * (x * np.roll(z, -1, 1) - np.roll(x, -1, 1) * z).sum(1)
    np.testing.assert_allclose(area, a[:, 4] * a[:, 5])
    np.testing.assert_allclose(p, box_to_corners(a)[:, [3, 2, 1, 0]][..., [0, 2]], atol=1e-12)


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        bev_iou(np.zeros((2, 6)), np.zeros((2, 7)))
    assert bev_iou(np.zeros((0, 7)), np.zeros((3, 7))).shape == (0, 3)
