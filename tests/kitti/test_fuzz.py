"""Fuzzed parsers never raise anything but KittiFormatError."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from augkit.errors import KittiFormatError
from augkit.kitti import parse_calib, parse_labels, read_split, read_velodyne
from tests.conftest import KITTI_ROOT

LABEL = (KITTI_ROOT / "training" / "label_2" / "000008.txt").read_text()
CALIB = (KITTI_ROOT / "training" / "calib" / "000001.txt").read_text()
token = st.sampled_from(
    ["Car", "DontCare", "-1", "0", "1.5", "nan", "inf", "-1e400", "1e400", "x", "", "3", "0.00", ":", "P2:", "\t", "é"]
)


def _mutate(text, data):
    toks = text.split(" ")
    for _ in range(data.draw(st.integers(1, 6))):
        op = data.draw(st.sampled_from(["replace", "delete", "insert", "cut"]))
        i = data.draw(st.integers(0, max(len(toks) - 1, 0)))
        if op == "replace" and toks:
            toks[i] = data.draw(token)
        elif op == "delete" and toks:
            del toks[i]
        elif op == "insert":
            toks.insert(i, data.draw(token))
        else:
            toks = toks[:i]
    return " ".join(toks)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_fuzz_labels(data):
    text = _mutate(LABEL, data)
    for with_score in (None, False, True):
        try:
            L = parse_labels(text, "f.txt", with_score=with_score)
            assert np.isfinite(L.boxes).all()
        except KittiFormatError:
            pass


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_fuzz_calib(data):
    try:
        c = parse_calib(_mutate(CALIB, data), "c.txt")
        assert np.isfinite(c.P2).all()
    except KittiFormatError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_fuzz_any_text(text):
    for fn in (lambda t: parse_labels(t, "f.txt"), lambda t: parse_calib(t, "c.txt")):
        try:
            fn(text)
        except KittiFormatError:
            pass


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200))
def test_fuzz_binary_files(tmp_path_factory, blob):
    d = tmp_path_factory.mktemp("fz")
    for name, fn in (("v.bin", read_velodyne), ("s.txt", read_split)):
        (d / name).write_bytes(blob)
        try:
            fn(d / name)
        except KittiFormatError:
            pass
