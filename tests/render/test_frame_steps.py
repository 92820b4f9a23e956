"""The entry modes and the step clock of ``augment_frame`` (augkit/augment/frame.py).

* The three entry modes agree: a frame sampled from its generator (``rng``), sampled from a
  scene prepared beforehand (``scene``, as ``render_dataset`` does on a reader thread), and
  re-created from the placements it recorded (``placements``) give the same image, depth,
  mask_2 and label_2 text. Planted bug caught: ``augment_placed`` rendering the cars in
  reversed order (the mask ids and the label lines of the new cars swap).
* The timing keys the benches read (bench/bench_render.py, bench_shading.py,
  bench_placement.py) are filled; ``render`` holds at least the seconds the renderer itself
  spent (measured around the real renderer's calls) and ``renders`` + ``renders_alone``
  count its calls; the steps' seconds add up to no more than the call took (no step counted
  twice). Planted bugs caught: the render step's ``clock.timed("render")`` removed (``render``
  below the renderer's own seconds); the shading step timed inside ``composite`` too (the sum
  exceeds the call's wall time).
"""

import time

import numpy as np
import pytest

from tests.conftest import KITTI_ROOT

pytestmark = pytest.mark.render

FID, SEED = "000004", 2


@pytest.fixture(scope="module")
def meshlib(tmp_path_factory):
    from augkit.lab.toy_meshlib import make_test_library

    return make_test_library(tmp_path_factory.mktemp("meshlib"), 4)


class _TimedRenderer:
    """The real renderer, with the seconds spent in its ``render`` calls and their number summed."""

    def __init__(self, renderer):
        self.renderer, self.seconds, self.calls = renderer, 0.0, 0

    def render(self, items, P2):
        t0 = time.perf_counter()
        try:
            return self.renderer.render(items, P2)
        finally:
            self.seconds += time.perf_counter() - t0
            self.calls += 1


@pytest.fixture(scope="module")
def sampled(meshlib, renderer):
    """``(inputs, augmenter, result, timings, seconds, (renderer calls, renderer seconds))`` of
    frame 000004, seed 2 (3 cars in 16 tries), shading on; the renderer's figures are of that
    call (a :class:`_TimedRenderer` around the real one)."""
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.dataset import frame_rng, scene_depth_of
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import load_frame

    f = load_frame(KITTI_ROOT, FID)
    depth, src = scene_depth_of(f, None)
    renderer.resize(*f.image_size)
    timed = _TimedRenderer(renderer)
    inputs, aug = FrameInputs(f, depth, src), Augmenter(AugmentConfig(), MeshLibrary(meshlib), timed)
    augment_frame(inputs, aug, rng=frame_rng(SEED, FID))  # warm-up: meshes uploaded, GL buffers sized
    timed.seconds, timed.calls = 0.0, 0
    t = {}
    t0 = time.perf_counter()
    res = augment_frame(inputs, aug, rng=frame_rng(SEED, FID), timings=t)
    seconds = time.perf_counter() - t0
    return inputs, aug, res, t, seconds, (timed.calls, timed.seconds)


def _same_outputs(a, b):
    assert np.array_equal(a.image, b.image)
    assert np.array_equal(a.depth, b.depth)
    assert np.array_equal(a.mask, b.mask)
    assert a.label_text == b.label_text


def test_entry_modes_agree(sampled):
    from augkit.augment import augment_frame
    from augkit.augment.dataset import frame_rng
    from augkit.augment.frame import prepare_scene

    inputs, aug, res, _, _, _ = sampled
    assert res.changed and len(res.placements) >= 2  # the order of the cars matters
    scene = prepare_scene(
        inputs.frame,
        aug.library,
        aug.cfg,
        rng=frame_rng(SEED, FID),
        scene_depth=inputs.scene_depth,
        depth_source=inputs.depth_source,
    )
    from_scene = augment_frame(inputs, aug, scene=scene)
    _same_outputs(res, from_scene)
    assert from_scene.record == res.record
    replayed = augment_frame(inputs, aug, rng=frame_rng(SEED, FID), placements=res.placements)
    _same_outputs(res, replayed)
    assert [c["try"] for c in replayed.record["cars"]] == [0] * len(res.placements)
    assert replayed.record["rejected"] == [] and replayed.record["tries"] == 0


def test_timing_keys_filled_once(sampled):
    _, _, res, t, seconds, (calls, gl_seconds) = sampled
    assert res.changed
    for key in ("scene", "placement", "render", "composite", "shading", "shading_calibration", "shading_blend"):
        assert t.get(key, 0.0) > 0.0, key
    assert t["renders"] >= 1 and t["renders"] + t.get("renders_alone", 0) == calls
    assert t["render"] >= gl_seconds
    # shading_calibration is the scene's calibration counted again; shading_blend is part of shading
    steps = sum(t[k] for k in ("scene", "placement", "render", "composite", "shading"))
    assert steps <= seconds
    assert steps > 0.5 * seconds  # (the steps are most of the call)
