"""The heading prior (augkit.placement.heading / prior) through the real render of one frame.

Planted bugs each test was run against and failed on, then reverted: the ray azimuth
``theta = h + alpha`` instead of ``h - alpha`` (sign flip): test_inserted_cars_point_along_the_road;
``for_mesh`` ignoring the field of view (every mesh feasible): test_a_mesh_that_fits_no_heading_is_not_drawn;
``draw_placement`` taking the prior path with both priors off (drawing the heading pair
first): test_heading_prior_none_gives_the_old_draws; the frame's vehicles not filtered to
Car / Van / Truck (the Misc of 000002 in the prior): test_prior_is_the_frames_vehicles.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import KITTI_ROOT

GOLDEN = Path(__file__).parent / "data" / "uniform_draws_f83e0e4.json"


def _library(folder, alphas):
    from augkit.lab.toy_meshlib import make_test_library

    lib = make_test_library(folder, len(alphas))
    idx = lib / "index.jsonl"
    recs = [json.loads(line) for line in idx.read_text().splitlines()]
    for r, a in zip(recs, alphas):
        r["alpha"] = float(a)
    idx.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in recs))
    return lib


def _augment(frame, lib_dir, renderer, seed, **placement):
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.meshlib import MeshLibrary
    from augkit.placement import PlacementConfig

    cfg = AugmentConfig(placement=PlacementConfig(**placement))
    return augment_frame(
        FrameInputs(frame),
        Augmenter(cfg, MeshLibrary(lib_dir), renderer),
        rng=np.random.default_rng([seed, int(frame.frame_id)]),
    )


def _diff_deg(a, b):
    return np.degrees(np.abs(np.mod(np.asarray(a) - np.asarray(b) + np.pi / 2, np.pi) - np.pi / 2))


@pytest.mark.parametrize("fid", ["000004", "000008"])
def test_inserted_cars_point_along_the_road(frames, renderer, tmp_path, fid):
    """In a frame whose vehicles all point along the road, every inserted car's heading lies
    within the prior's spread of one of theirs (modulo 180 deg) and its viewpoint is its mesh's."""
    f = frames[fid]
    veh = np.isin(f.labels.type, ["Car", "Van", "Truck"])
    ry = f.labels.rotation_y[veh]
    assert _diff_deg(ry[:, None], ry[None, :]).max() < 10  # the frame: all along the road
    lib = _library(tmp_path / "lib", np.linspace(-3.0, 3.0, 9))
    spread = 5.0
    n, old_off = 0, []
    for seed in range(4):
        rec = _augment(f, lib, renderer, seed, heading_spread_deg=spread).record
        assert rec["placement"]["heading"]["source"] == "labels"
        for c in rec["cars"]:
            d = _diff_deg(c["box"][6], ry).min()
            # the spread, and label rounding (0.01 rad = 0.57 deg)
            assert d <= spread + 0.6, (c["box"], ry, d)
            assert abs(c["heading_target"] - c["box"][6]) < 0.006 + 1e-9 and c["heading_source"] == "labels"
            # the viewpoint is the mesh's, perturbed at most 10 deg (+ label rounding)
            dv = math.degrees(abs((c["alpha"] - c["alpha_source"] + math.pi) % (2 * math.pi) - math.pi))
            assert dv <= 10.0 + 0.6, c
            n += 1
        old = _augment(f, lib, renderer, seed, heading_prior="none").record
        old_off += [_diff_deg(c["box"][6], ry).min() for c in old["cars"]]
    assert n >= 6
    assert max(old_off) > spread + 0.6  # the paper's rays do turn cars across the road here


def test_a_mesh_that_fits_no_heading_is_not_drawn(frames, renderer, tmp_path):
    """Side views (alpha 0 / 180 deg) need a car crossing the road in frame 000004 (headings
    +-90 deg): the ray would point 90 deg to the side, outside the image."""
    f = frames["000004"]
    lib = _library(tmp_path / "lib", [0.0, math.pi - 0.05, -1.6])
    rec = _augment(f, lib, renderer, 0).record
    assert rec["placement"]["excluded_meshes"] == ["meshes/000000_0.glb", "meshes/000000_1.glb"]
    assert {c["mesh"] for c in rec["cars"]} <= {"meshes/000000_2.glb"}
    assert all(r["mesh"] == "meshes/000000_2.glb" for r in rec["rejected"])
    only_side = _library(tmp_path / "side", [0.0, 0.1])
    rec = _augment(f, only_side, renderer, 0).record
    assert rec["status"] == "unchanged" and "viewpoint" in rec["reason"] and rec["tries"] == 0


def test_prior_is_the_frames_vehicles(frames):
    from augkit.placement import DatasetVehicles, frame_heading_prior

    fov = (-0.7, 0.7)
    f2 = frames["000002"]  # Misc (ry -1.47) and Car (ry -1.58)
    hp = frame_heading_prior("labels", f2.labels, None, fov, spread_deg=5, perturb_deg=10)
    assert hp.source == "labels" and np.allclose(hp.heading, [np.mod(-1.58, np.pi)])
    # frame 000000 has no vehicle: the dataset's, read from every label file of the root
    v = DatasetVehicles.from_root(KITTI_ROOT)
    assert len(v) == 11 and v.n_files == 5  # 000001: Truck + Car; 000002: Car; 000004: 2 Cars; 000008: 6 Cars
    hp0 = frame_heading_prior("labels", frames["000000"].labels, v, fov, spread_deg=5, perturb_deg=10)
    assert hp0.source == "dataset" and len(hp0.heading) == 11
    assert frame_heading_prior("none", f2.labels, v, fov, spread_deg=5, perturb_deg=10) is None


def test_heading_prior_none_gives_the_old_draws(tmp_path):
    """``--heading-prior none --support none --placement-prior uniform``: every try of every
    frame (mesh, box, viewpoint, perturbation, reason) is the one the code before the priors
    drew. The golden file was written by that code (commit f83e0e4): from a checkout of it,
    the tries of ``render_dataset(data/kitti, make_test_library(tmp, 4), out, seed=3)``'s
    manifest, per frame (tests/placement/data/uniform_draws_f83e0e4.json)."""
    from augkit.augment import AugmentConfig, render_dataset
    from augkit.lab.toy_meshlib import make_test_library
    from augkit.placement import PlacementConfig, SupportConfig

    lib = make_test_library(tmp_path / "lib", 4)
    cfg = AugmentConfig(
        placement=PlacementConfig(heading_prior="none", placement_prior="uniform", support=SupportConfig(mode="none"))
    )
    out = tmp_path / "out"
    render_dataset(KITTI_ROOT, lib, out, cfg=cfg, seed=3, progress=False)
    golden = json.loads(GOLDEN.read_text())
    for line in (out / "manifest.jsonl").read_text().splitlines():
        r = json.loads(line)
        g = golden[r["frame"]]
        assert r["tries"] == g["tries"], r["frame"]
        assert [[c["try"], c["mesh"], c["box"], c["alpha"], c["perturb_deg"]] for c in r["cars"]] == g["cars"]
        assert [[c["try"], c["mesh"], c["box"], c["alpha"], c["perturb_deg"], c["reason"]] for c in r["rejected"]] == g[
            "rejected"
        ], r["frame"]
        assert all(c["heading_source"] is None and c["support"] is None for c in r["cars"])
