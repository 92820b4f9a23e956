"""augkit.lab.output_tree: the comparison behind every same-bytes test and benchmark.

Planted bugs, each run once and seen to fail (then reverted): ``_strip`` not applied to list
items (test_timing_keys_aside_and_nothing_else: the JSONL records with other ``seconds``
differ); a PNG's pixels counted over its channels, without ``max(2)``
(test_png_difference_says_how: 2 px for the one pixel that differs in 2 channels).
"""

from __future__ import annotations

import json

import cv2
import numpy as np

from augkit.lab.output_tree import output_tree, tree_differences


def _write(root, seconds, value, pixel):
    (root / "sub").mkdir(parents=True)
    (root / "a.jsonl").write_text(
        "\n".join(json.dumps({"frame": f, "seconds": seconds * f, "v": value}) for f in range(3)) + "\n"
    )
    (root / "sub" / "b.json").write_text(json.dumps({"timings": {"render": seconds}, "cars": [{"elapsed_s": seconds}]}))
    img = np.zeros((4, 6, 3), np.uint8)
    img[2, 5] = pixel
    cv2.imwrite(str(root / "sub" / "c.png"), img)


def test_timing_keys_aside_and_nothing_else(tmp_path):
    _write(tmp_path / "x", 1.5, 7, (9, 9, 9))
    _write(tmp_path / "y", 2.25, 7, (9, 9, 9))  # other times only
    _write(tmp_path / "z", 1.5, 8, (9, 9, 9))  # another value
    x, y, z = (output_tree(tmp_path / n) for n in "xyz")
    assert sorted(x) == ["a.jsonl", "sub/b.json", "sub/c.png"]
    assert x == y and not tree_differences(x, y)
    assert tree_differences(x, z) == ["a.jsonl"]


def test_png_difference_says_how(tmp_path):
    _write(tmp_path / "x", 1.0, 1, (9, 9, 9))
    _write(tmp_path / "y", 1.0, 1, (9, 14, 11))
    (tmp_path / "y" / "extra.txt").write_text("only here")
    d = tree_differences(output_tree(tmp_path / "x"), output_tree(tmp_path / "y"))
    assert d == ["extra.txt", "sub/c.png (1 px differ, max 5, rows 2-2, cols 5-5)"]
