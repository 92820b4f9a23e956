"""A library car's label width is its body's, without side mirrors (KITTI's convention)."""

import json

import numpy as np


def test_label_width_excludes_side_mirrors(tmp_path):
    import trimesh

    from augkit.augment.meshlib import MeshLibrary

    l, h, w = 4.0, 1.5, 1.7
    body = trimesh.creation.box(extents=(l, h, w))
    body.apply_translation((0.0, -h / 2, 0.0))
    parts = [body]
    for side in (1.0, -1.0):  # mirrors: 12 cm out of each side at 60 % of the height, 20 cm long
        m = trimesh.creation.box(extents=(0.2, 0.12, 0.12))
        m.apply_translation((0.6, -0.6 * h, side * (w / 2 + 0.06)))
        parts.append(m)
    mesh = trimesh.util.concatenate(parts)
    (tmp_path / "meshes").mkdir()
    mesh.export(tmp_path / "meshes" / "car.glb")
    rec = {"file": "meshes/car.glb", "dims_lhw": [l, h, w], "alpha": 0.3}
    (tmp_path / "index.jsonl").write_text(json.dumps(rec) + "\n")
    lib = MeshLibrary(tmp_path)
    choice = lib.choice(0)
    assert np.isclose(np.ptp(np.asarray(lib.mesh(0).vertices)[:, 2]), w + 0.24)  # the mesh has its mirrors
    dims, centre = choice.tight_box()
    np.testing.assert_allclose(dims, [l, h, w], atol=1e-6)  # the label's width: the body's
    np.testing.assert_allclose(centre, [0.0, 0.0, 0.0], atol=1e-6)
