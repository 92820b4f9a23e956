"""augkit.augment.png: the PNGs augkit render writes decode to the same arrays in OpenCV and Pillow."""

import io

import numpy as np
import pytest

from tests.conftest import KITTI_ROOT


@pytest.mark.parametrize("kind", ["rgb", "u16", "u8", "tiny"])
def test_encode_png_round_trips_in_opencv_and_pillow(kind):
    import cv2
    from PIL import Image

    from augkit.augment.png import encode_png
    from augkit.kitti import read_image

    rng = np.random.default_rng(0)
    if kind == "rgb":
        a = read_image(KITTI_ROOT / "training" / "image_2" / "000008.png")
    elif kind == "u16":
        a = rng.integers(0, 65536, size=(375, 1242), dtype=np.uint16)
        a[:, :600] = 0
    elif kind == "u8":
        a = np.zeros((375, 1242), np.uint8)
        a[100:200, 300:500] = 3
    else:
        a = rng.integers(0, 256, size=(1, 1, 3), dtype=np.uint8)
    b = encode_png(a)
    assert b == encode_png(a.copy())  # the bytes depend on the array only
    c = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED)
    if a.ndim == 3:
        c = c[:, :, ::-1]
    assert c.dtype == a.dtype and np.array_equal(c, a)
    p = np.asarray(Image.open(io.BytesIO(b)))
    assert np.array_equal(p.astype(a.dtype), a)


def test_encode_png_rejects_other_arrays():
    from augkit.augment.png import encode_png

    for bad in (np.zeros((4, 4), np.int32), np.zeros((4, 4, 4), np.uint8), np.zeros((0, 5), np.uint8)):
        with pytest.raises(ValueError):
            encode_png(bad)
