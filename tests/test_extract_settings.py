"""extract-meshes into an existing library with other settings (issue 17: "the same for
extract-meshes settings"): a mesh is reused only when everything it was made from is the
same -- its record, the frame's files, the shape space, the texture settings and the
--masks given -- so other settings re-texture it instead of keeping the old GLB silently.

Planted bug this catches: a reuse key without the texture settings or the masks (the mesh
of the first run kept: n_reused 1 where 0 is due).
"""

import numpy as np

from tests.conftest import KITTI_ROOT
from tests.texture.fixtures import shape_records, write_shapes


def test_other_settings_retexture_instead_of_reusing(tmp_path):
    from dataclasses import replace

    from augkit.kitti import load_frame, write_mask
    from augkit.texture import extract_library
    from augkit.texture.texturing import TextureConfig

    shapes = write_shapes(tmp_path / "S.jsonl", shape_records(KITTI_ROOT, ["000002"]))
    lib = tmp_path / "MESHLIB"
    first = extract_library(KITTI_ROOT, shapes, lib, min_quality="all", progress=False)
    assert len(first.entries) == 1 and first.n_reused == 0
    again = extract_library(KITTI_ROOT, shapes, lib, min_quality="all", progress=False)
    assert again.n_reused == 1 and again.entries == first.entries  # the same settings: reused
    other = extract_library(
        KITTI_ROOT, shapes, lib, min_quality="all", progress=False, cfg=replace(TextureConfig(), min_cos=0.3)
    )
    assert other.n_reused == 0  # other texture settings: made again
    f = load_frame(KITTI_ROOT, "000002")
    masks = tmp_path / "masks"
    masks.mkdir()
    m = np.zeros(f.image.shape[:2], np.uint8)
    x1, y1, x2, y2 = np.round(f.labels.bbox[first.entries[0]["label_index"]]).astype(int)
    m[y1:y2, x1:x2] = first.entries[0]["label_index"] + 1
    write_mask(masks / "000002.png", m)
    with_masks = extract_library(KITTI_ROOT, shapes, lib, min_quality="all", progress=False, masks_dir=masks)
    assert with_masks.n_reused == 0  # --masks given now: made again
