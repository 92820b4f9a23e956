"""The parametric car family: >= 50 distinct watertight metric cars, deterministic, canonical."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from augkit.errors import ShapeSpaceError
from augkit.shape.assets import CAR_CLASSES, front_score
from augkit.shape.parametric import (
    SPEC_PATH,
    CarParams,
    generate_car,
    load_family_spec,
    parametric_asset,
    sample_family,
)

#: Plausible metric extents (l, h, w) per class, a little wider than the spec's ranges
#: (the AABB includes the wheels; the width is the body's, without mirrors).
PLAUSIBLE = {
    "small_car": ((3.5, 4.35), (1.38, 1.60), (1.60, 1.80)),
    "car": ((4.25, 5.0), (1.36, 1.55), (1.74, 1.88)),
    "large_car": ((4.9, 5.3), (1.38, 1.57), (1.82, 1.97)),
    "suv": ((4.3, 5.0), (1.55, 1.85), (1.78, 2.02)),
}


@pytest.fixture(scope="module")
def family():
    return sample_family(13, seed=0)


def _digest(mesh) -> str:
    return hashlib.sha256(mesh.vertices.tobytes() + mesh.faces.tobytes()).hexdigest()


def test_family_has_at_least_50_distinct_watertight_metric_cars(family):
    assert len(family) == 52
    assert len({_digest(m) for _, m in family}) == len(family)
    assert len({r.name for r, _ in family}) == len(family)
    for rec, mesh in family:
        assert mesh.is_watertight, rec.name
        assert mesh.volume > 0, rec.name
        assert len(mesh.faces) <= 20000, rec.name
        # Seven closed parts: body, four wheels and two mirrors, each watertight and outward wound.
        parts = mesh.split(only_watertight=False)
        assert len(parts) == 7 and all(p.is_watertight and p.volume > 0 for p in parts), rec.name
        # A car fills 50-80 % of its (mirror-free) box.
        assert 0.5 < mesh.volume / np.prod(rec.dims_lhw) < 0.8, rec.name


def test_family_dims_are_class_plausible(family):
    counts = {c: 0 for c in CAR_CLASSES}
    for rec, mesh in family:
        counts[rec.car_class] += 1
        l, h, w = mesh.extents[0], mesh.extents[1], mesh.metadata["body_width"]
        assert np.allclose(rec.dims_lhw, (l, h, w), atol=1e-4)
        # Mirrors stick out 5-16 cm a side past the body (KITTI widths leave them out).
        assert np.isclose(rec.width_mirrors, mesh.extents[2], atol=1e-4)
        assert 0.1 < rec.width_mirrors - w < 0.32, rec.name
        (l0, l1), (h0, h1), (w0, w1) = PLAUSIBLE[rec.car_class]
        assert l0 <= l <= l1 and h0 <= h <= h1 and w0 <= w <= w1, (rec.name, l, h, w)
    assert counts == {c: 13 for c in CAR_CLASSES}
    # Class order by size where it should hold: SUVs are the tallest, large cars the longest.
    mean = {c: np.mean([m.extents for r, m in family if r.car_class == c], axis=0) for c in CAR_CLASSES}
    assert mean["small_car"][0] < mean["car"][0] < mean["large_car"][0]
    assert mean["suv"][1] > max(mean[c][1] for c in ("small_car", "car", "large_car"))


def test_family_is_deterministic_bytes():
    a = sample_family(2, seed=7)
    b = sample_family(2, seed=7)
    for (ra, ma), (rb, mb) in zip(a, b):
        assert ra == rb
        assert ma.vertices.tobytes() == mb.vertices.tobytes()
        assert ma.faces.tobytes() == mb.faces.tobytes()
    c = sample_family(2, seed=8)
    assert all(_digest(ma) != _digest(mc) for (_, ma), (_, mc) in zip(a, c))


def test_member_does_not_depend_on_family_size(family):
    rec, mesh = parametric_asset("suv", 4, seed=0)
    rec52, mesh52 = [x for x in family if x[0].name == rec.name][0]
    assert rec == rec52 and mesh.vertices.tobytes() == mesh52.vertices.tobytes()


def test_family_is_in_canonical_frame(family):
    for rec, mesh in family:
        lo, hi = mesh.bounds
        assert abs(hi[1]) < 1e-9, rec.name  # wheels touch y = 0 (y down)
        assert abs(lo[0] + hi[0]) < 1e-9 and abs(lo[2] + hi[2]) < 1e-9, rec.name
        assert front_score(mesh) > 0, rec.name  # roof behind centre, hood lower than the tail


def test_front_is_at_plus_x_by_construction():
    mesh = generate_car(CarParams())
    v = mesh.vertices
    length = mesh.extents[0]
    height = lambda sel: -v[sel, 1].min()  # noqa: E731 - highest point (y down)
    front = v[:, 0] > 0.45 * length
    rear = v[:, 0] < -0.45 * length
    # Nose (43 % of the height) is lower than the tail top (50 %); the roof peak is rear of the cowl.
    assert height(front) < height(rear)
    roof = v[:, 1] < v[:, 1].min() + 0.005
    assert v[roof, 0].mean() < 0.5 * length - CarParams().hood_frac * length


def test_generate_car_validates_params():
    with pytest.raises(ShapeSpaceError, match="unknown car parameter.*lenght.*valid"):
        generate_car({"lenght": 4.0})
    with pytest.raises(ShapeSpaceError, match="roof"):
        generate_car(CarParams(hood_frac=0.4, windshield_frac=0.2, rear_window_frac=0.2, deck_frac=0.1))
    with pytest.raises(ShapeSpaceError, match="positive"):
        generate_car(CarParams(width=-1.0))
    with pytest.raises(ShapeSpaceError, match="arch"):
        generate_car(CarParams(wheel_radius=0.5))


def test_spec_loads_and_rejects_unknown_keys(tmp_path):
    spec = load_family_spec()
    assert set(spec) == set(CAR_CLASSES)
    for cls, block in spec.items():
        assert 0.0 <= block["hatch_probability"] <= 1.0
        for lo, hi in block["ranges"].values():
            assert lo <= hi
    doc = json.loads(SPEC_PATH.read_text())
    doc["classes"]["car"]["ranges"]["wheelbase"] = [2.6, 2.9]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ShapeSpaceError, match=r"car\.ranges: unknown parameter\(s\) \['wheelbase'\]; valid"):
        load_family_spec(bad)
    bad.write_text('{"classes": {"car": {"ranges": {"length": [4, 5]}}}}')
    with pytest.raises(ShapeSpaceError, match="missing parameter"):
        load_family_spec(bad)
    bad.write_text('{"classes": {\n  "car": [1, 2,]}}')
    with pytest.raises(ShapeSpaceError, match=r"bad\.json:2: invalid JSON"):
        load_family_spec(bad)
