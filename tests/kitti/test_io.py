"""KITTI readers and writers on the bundled frames: byte round trips, known values, one-line
errors naming file and line.

Planted bug these tests catch (run once, reverted): the label's location read one column
late (``a[:, 11:14]``, an off-by-one): the byte round trips and test_label_values fail."""

import shutil

import numpy as np
import pytest

from augkit.errors import KittiFormatError
from augkit.kitti import (
    format_calib,
    format_labels,
    list_frames,
    load_frame,
    parse_calib,
    read_calib,
    read_depth,
    read_image,
    read_label,
    read_split,
    read_velodyne,
    resolve_root,
    write_calib,
    write_depth,
    write_image,
    write_label,
    write_split,
    write_velodyne,
)
from tests.conftest import KITTI_PARTIAL, KITTI_ROOT, REPO

GOLDEN = REPO / "tests" / "eval" / "golden"  # the repository's copy (../shared has the same files)


def _label_files():
    files = sorted(KITTI_ROOT.glob("**/label_2/*.txt"))
    assert len(files) == 6
    return files


@pytest.mark.parametrize("path", _label_files(), ids=lambda p: p.stem)
def test_label_roundtrip_bytes(path, tmp_path):
    L = read_label(path)
    assert format_labels(L) == path.read_text()
    write_label(tmp_path / "x.txt", L)
    assert (tmp_path / "x.txt").read_bytes() == path.read_bytes()


def test_prediction_roundtrip_bytes():
    """Every prediction file of the golden set (16 columns) reads and formats back to its bytes."""
    files = sorted((GOLDEN / "pred").glob("*.txt"))
    assert len(files) == 60 and sum(p.stat().st_size > 0 for p in files) >= 40
    for p in files:
        assert format_labels(read_label(p, with_score=True)) == p.read_text()


def test_label_values(frames):
    L = frames["000008"].labels
    assert len(L) == 10 and (L.type == "Car").sum() == 6 and (L.type == "DontCare").sum() == 4
    np.testing.assert_allclose(L.boxes[0], [-2.70, 1.74, 3.68, 1.60, 1.57, 3.23, -1.29])
    assert L.occluded[0] == 3 and L.truncated[0] == 0.88 and L.score is None


@pytest.mark.parametrize(
    "line, msg",
    [
        ("Car 0.00 0 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10", "expected 15 or 16 columns, got 14"),
        ("Car 0.00 0 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 x", "column 'rotation_y': expected a number, got 'x'"),
        ("Car 0.00 0 nan 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1", "column 'alpha': value must be finite"),
        ("Car 0.00 5 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1", "column 'occluded'"),
        ("Car 1.50 0 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1", "column 'truncated'"),
        ("Car 0.00 0 1.0 5 2 3 4 1.5 1.6 3.9 1 2 10 0.1", "x1 <= x2"),
        ("Car 0.00 0 1.0 1 2 3 4 -1.5 1.6 3.9 1 2 10 0.1", "dimensions h w l must be >= 0"),
        ("1.0 0.00 0 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1", "expected an object type"),
        (
            "Cars 0.00 0 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1",
            "column 'type': expected an object type (Car, Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram, "
            "Misc, DontCare), got 'Cars'",
        ),
        ("car 0.00 0 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1", "got 'car' (did you mean 'Car'?)"),
        ("Bus 0.00 0 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1", "got 'Bus'"),
    ],
)
def test_label_errors_name_file_and_line(tmp_path, line, msg):
    good = "Car 0.00 0 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1\n"
    p = tmp_path / "000042.txt"
    p.write_text(good + line + "\n")
    with pytest.raises(KittiFormatError) as e:
        read_label(p)
    assert str(e.value).startswith(f"{p}:2: ") and msg in str(e.value)


def test_prediction_needs_score(tmp_path):
    p = tmp_path / "p.txt"
    p.write_text("Car -1 -1 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1\n")
    with pytest.raises(KittiFormatError, match=r"p.txt:1: expected 16 columns, got 15 \(a prediction needs a score"):
        read_label(p, with_score=True)
    p.write_text("Car -1 -1 1.0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1 0.9\n")
    assert read_label(p, with_score=True).score.tolist() == [0.9]
    with pytest.raises(KittiFormatError, match="expected 15 columns"):
        read_label(p, with_score=False)
    p.write_text("")
    assert len(read_label(p)) == 0


def test_calib_roundtrip_and_errors(tmp_path):
    src = KITTI_ROOT / "training" / "calib" / "000000.txt"
    c = read_calib(src)
    assert format_calib(c) == src.read_text()
    write_calib(tmp_path / "c.txt", c)
    assert (tmp_path / "c.txt").read_bytes() == src.read_bytes()
    assert c.P2[0, 0] == pytest.approx(707.0493)
    lines = src.read_text().splitlines()
    with pytest.raises(KittiFormatError, match=r"missing calib key\(s\) R0_rect"):
        parse_calib("\n".join(l for l in lines if not l.startswith("R0_rect")), "c.txt")
    bad = "\n".join(l if not l.startswith("P2") else l + " 1.0" for l in lines)
    with pytest.raises(KittiFormatError, match=r"c.txt:3: P2: expected 12 values, got 13"):
        parse_calib(bad, "c.txt")
    with pytest.raises(KittiFormatError, match=r"c.txt:6: Tr_velo_to_cam: value must be finite"):
        parse_calib(
            "\n".join(
                l
                if not l.startswith("Tr_velo")
                else l.replace("7.533745000000e-03", "nan", 1).replace(l.split()[1], "nan", 1)
                for l in lines
            ),
            "c.txt",
        )
    with pytest.raises(KittiFormatError, match=r"c.txt:1: expected 'KEY: values'"):
        parse_calib("garbage\n" + src.read_text(), "c.txt")


def test_velodyne(tmp_path):
    src = KITTI_ROOT / "training" / "velodyne" / "000008.bin"
    pts = read_velodyne(src)
    assert pts.shape == (17238, 4) and pts.dtype == np.float32
    write_velodyne(tmp_path / "v.bin", pts)
    assert (tmp_path / "v.bin").read_bytes() == src.read_bytes()
    (tmp_path / "t.bin").write_bytes(src.read_bytes()[:-6])
    with pytest.raises(KittiFormatError, match=r"t.bin: size 275802 bytes is not a multiple of 16"):
        read_velodyne(tmp_path / "t.bin")
    bad = pts.copy()
    bad[7, 1] = np.nan
    write_velodyne(tmp_path / "n.bin", bad)
    with pytest.raises(KittiFormatError, match=r"n.bin: point 7 \(of 17238\) is not finite"):
        read_velodyne(tmp_path / "n.bin")
    (tmp_path / "e.bin").write_bytes(b"")
    assert read_velodyne(tmp_path / "e.bin").shape == (0, 4)


def test_images_and_depth(tmp_path):
    img = read_image(KITTI_ROOT / "training" / "image_2" / "000000.png")
    assert img.shape == (370, 1224, 3) and img.dtype == np.uint8
    pal = read_image(KITTI_PARTIAL / "training" / "image_2" / "000007.png")  # palette PNG decodes to RGB
    assert pal.shape == (375, 1242, 3)
    write_image(tmp_path / "i.png", img)
    np.testing.assert_array_equal(read_image(tmp_path / "i.png"), img)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(KittiFormatError, match="broken.png: image does not decode"):
        read_image(tmp_path / "broken.png")
    rng = np.random.default_rng(0)
    d = np.round(rng.uniform(0, 80, (375, 1242)) * 256) / 256
    d[rng.random(d.shape) < 0.3] = 0
    write_depth(tmp_path / "d.png", d)
    back = read_depth(tmp_path / "d.png")
    np.testing.assert_array_equal(back, d.astype(np.float32))
    write_depth(tmp_path / "d2.png", back)
    assert (tmp_path / "d2.png").read_bytes() == (tmp_path / "d.png").read_bytes()
    with pytest.raises(ValueError, match="NaN"):
        write_depth(tmp_path / "x.png", np.full((4, 4), np.nan))
    assert not (tmp_path / "x.png").exists() and not list(tmp_path.glob(".x.*"))


def test_splits(tmp_path):
    write_split(tmp_path / "val.txt", [8, 1, 4])
    assert (tmp_path / "val.txt").read_text() == "000008\n000001\n000004\n"
    assert read_split(tmp_path / "val.txt") == ["000008", "000001", "000004"]
    (tmp_path / "bad.txt").write_text("000001\n00a002\n")
    with pytest.raises(KittiFormatError, match=r"bad.txt:2: expected a frame id"):
        read_split(tmp_path / "bad.txt")
    (tmp_path / "dup.txt").write_text("1\n2\n000001\n")
    with pytest.raises(KittiFormatError, match=r"dup.txt:3: frame id 000001 repeats line 1"):
        read_split(tmp_path / "dup.txt")


def test_roots_and_frames():
    assert resolve_root(KITTI_ROOT) == KITTI_ROOT / "training"
    assert resolve_root(KITTI_ROOT / "training") == KITTI_ROOT / "training"
    assert list_frames(KITTI_ROOT) == ["000000", "000001", "000002", "000004", "000008"]
    with pytest.raises(KittiFormatError, match="not a KITTI object root"):
        resolve_root(KITTI_ROOT / "training" / "calib")
    f = load_frame(KITTI_PARTIAL, 7)
    assert f.points_velo is None and (f.labels.type == "Car").sum() == 3
    with pytest.raises(KittiFormatError, match="velodyne file not found"):
        load_frame(KITTI_PARTIAL, 7, velodyne=True)


def _copy_frame(tmp_path, fid="000008"):
    root = tmp_path / "training"
    for sub, ext in (("image_2", "png"), ("calib", "txt"), ("label_2", "txt"), ("velodyne", "bin")):
        (root / sub).mkdir(parents=True)
        shutil.copy(KITTI_ROOT / "training" / sub / f"{fid}.{ext}", root / sub / f"{fid}.{ext}")
    return root


def test_image_that_disagrees_with_its_frame(tmp_path):
    root = _copy_frame(tmp_path)
    # frame 000000's smaller image in place of 000008's: a label box reaches past its border
    shutil.copy(KITTI_ROOT / "training" / "image_2" / "000000.png", root / "image_2" / "000008.png")
    with pytest.raises(
        KittiFormatError, match=r"000008.png: image is 1224x370 but .*label_2/000008.txt:\d+ has a 2D box"
    ):
        load_frame(root, "000008")
    # a half-size image disagrees with the calib's principal point
    img = read_image(KITTI_ROOT / "training" / "image_2" / "000000.png")[::2, ::2]
    write_image(root / "image_2" / "000008.png", np.ascontiguousarray(img))
    with pytest.raises(KittiFormatError, match=r"image is 612x185 but calib .* principal point"):
        load_frame(root, "000008")


def test_input_never_modified(tmp_path):
    before = {p: p.read_bytes() for p in KITTI_ROOT.rglob("*") if p.is_file()}
    for fid in list_frames(KITTI_ROOT):
        load_frame(KITTI_ROOT, fid)
    assert {p: p.read_bytes() for p in KITTI_ROOT.rglob("*") if p.is_file()} == before


def test_atomic_outputs_get_the_usual_file_mode(tmp_path):
    import os

    mask = os.umask(0)
    os.umask(mask)
    write_label(tmp_path / "l.txt", read_label(KITTI_ROOT / "training" / "label_2" / "000008.txt"))
    assert (tmp_path / "l.txt").stat().st_mode & 0o777 == 0o666 & ~mask
