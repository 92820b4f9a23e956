"""One frame of ``augkit render``: place -> render -> exact tests -> composite -> labels.

:func:`augment_frame` takes a :class:`FrameInputs` (a loaded :class:`augkit.kitti.Frame` and
what is known of its scene) and an :class:`Augmenter` (settings, mesh library, renderer) and
returns an :class:`AugmentedFrame` (image, depth, mask, label text, manifest record); writing
files is the caller's job (:mod:`augkit.augment.dataset`). It dispatches to the two entry
points, :func:`augment_sampled` and :func:`augment_placed`, after :func:`prepare_scene` when
the caller has not prepared the scene. The steps: :func:`_draw_cars` (place),
:func:`_render` (one GL pass + depth test: :class:`Rendered`), :func:`_exact_failure`,
:func:`_composite` (:class:`Composited`) and :func:`_labels` (:class:`FrameLabels`); the
pixel work of each is in :mod:`augkit.augment.composite`. Each step's seconds go to a
:class:`StepClock`. Randomness comes only from the ``rng`` given (the dataset seeds it per
frame from ``(seed, frame id)``), so a frame's result does not depend on which worker runs it
or in what order.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np

from augkit.augment.composite import (
    Visible,
    blend_window,
    box_after_hiding,
    composite_depth,
    fill_noise,
    frame_mask,
    scene_occlusion,
    visible_cars,
)
from augkit.augment.shading import ShadingConfig, calibrate_frame, shade_and_blend
from augkit.errors import KittiFormatError
from augkit.geometry import box_to_corners, project
from augkit.kitti import Labels, format_labels, resolve_root
from augkit.placement import (
    GroundConfig,
    GroundPlane,
    GroundPlaneError,
    Placement,
    PlacementConfig,
    check_placement,
    fit_ground_plane,
    sort_points,
)
from augkit.placement.heading import frame_heading_prior
from augkit.placement.prior import PositionPrior, draw_placement
from augkit.placement.support import SupportMap, image_fov_deg, scanner_origin

#: Representative occluded fraction of each KITTI occlusion level (to combine an original
#: level with the part a new car hides): 0 fully visible, 1 partly, 2 largely occluded.
_LEVEL_FRACTION = {0: 0.0, 1: 0.3, 2: 0.65}


@dataclass(frozen=True)
class AugmentConfig:
    """Settings of the augmentation of one frame."""

    num_cars: int = 3
    """Cars placed per frame where they fit (the paper: up to 3)."""
    placement: PlacementConfig = PlacementConfig()
    ground: GroundConfig = GroundConfig()
    ground_height: float | None = None
    """Camera height above a level road (m) for frames without LIDAR or without a fit; None: skip them."""
    road_masks: str | None = None
    """``--road-masks DIR``: per-frame road masks ``DIR/NNNNNN.png`` (non-zero = road); a car's
    footprint must project onto them (``PlacementConfig.min_on_road``). None: no masks."""
    shading: ShadingConfig = ShadingConfig()
    """Contact shadow, light gain and edge sharpness of the inserted cars (image only;
    ``augkit.augment.shading``, docs/realism.md)."""
    occlusion_thresholds: tuple[float, float] = (0.05, 0.5)
    """Occluded fractions that separate KITTI occlusion levels 0 / 1 / 2."""
    max_hide_labelled: float = 0.8
    """Exact test: a new car may hide at most this fraction of a labelled object's visible pixels."""
    dontcare_noise: bool = False
    """Fill DontCare regions with uniform noise (supplement of the paper), outside the new cars."""
    bbox2d: str = "projected"
    """2D box written into the label lines. ``"projected"`` (the default): KITTI's own
    convention, the projected 3D box clipped to the image
    (KITTI's 2D boxes are the projections of its 3D boxes, also for occluded objects: IoU
    0.965-0.98 on the bundled frames, where the cars' pixels fill only about 0.88 of them,
    bench/bench_render_labels.py); hidden real objects then keep their 2D box and only their
    occlusion level changes. ``"mask"``: the box of the car's visible pixels (mask_2), and
    a real object a new car hides gets the box of what is left of it (a second convention
    beside KITTI's in a mixed training set). The manifest's ``cars`` record the visible box either way; its
    ``updated_labels`` record the 2D box written (kept as it was with ``"projected"``)."""
    min_mesh_quality: float = 0.5
    """Quality gate of the mesh library: draw only meshes whose index ``quality.score`` is at
    least this (``augkit.formats.quality``; 0: every mesh, the old behaviour)."""

    def __post_init__(self):
        if not 0.0 <= self.min_mesh_quality <= 1.0:
            raise ValueError(f"min_mesh_quality must be in [0, 1], got {self.min_mesh_quality}")
        if self.num_cars < 0:
            raise ValueError(f"num_cars must be >= 0, got {self.num_cars}")
        if self.bbox2d not in ("mask", "projected"):
            raise ValueError(f"bbox2d must be 'mask' or 'projected', got {self.bbox2d!r}")


@dataclass(frozen=True, eq=False)
class AugmentedFrame:
    """The outputs of one frame.

    ``image`` (H, W, 3) uint8 RGB; ``depth`` (H, W) float32 m (0 = unknown); ``mask`` (H, W)
    int32 (``k + 1`` on the visible pixels of label line ``k``); ``label_text`` the new
    ``label_2`` file; ``record`` the manifest line (JSON-ready); ``changed`` False when the
    image is the input's (its bytes can be copied).
    """

    image: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    label_text: str
    record: dict
    changed: bool
    placements: list = field(default_factory=list)


def _label_lines(frame) -> list[str]:
    text = frame.path("label_2").read_text(encoding="ascii")
    return [ln.rstrip("\r") for ln in text.split("\n") if ln.strip()]


def _edit_line(line: str, occluded: int, bbox) -> str:
    """The label line with its occlusion and 2D box (unless None) replaced; every other token kept as written."""
    t = line.split()
    t[2] = str(int(occluded))
    if bbox is not None:
        t[4:8] = [f"{v:.2f}" for v in bbox]
    return " ".join(t)


def unchanged_frame(frame, scene_depth, record: dict, input_mask=None) -> AugmentedFrame:
    """A frame written as it came (no car fits, or no ground plane); the record says why."""
    W, H = frame.image_size
    depth = np.zeros((H, W), np.float32) if scene_depth is None else scene_depth.astype(np.float32)
    lines = _label_lines(frame)
    mask = frame_mask(frame.labels, scene_depth, None, frame.calib.P2, (W, H), input_mask=input_mask)
    return AugmentedFrame(frame.image, depth, mask, "".join(ln + "\n" for ln in lines), record, False)


@dataclass(frozen=True, eq=False)
class Scene:
    """What augmenting a frame needs before any car is tried (no GL; :func:`prepare_scene`)."""

    g_place: np.random.Generator
    """Placement and noise streams of the frame's generator."""
    g_noise: np.random.Generator
    real: np.ndarray
    """Indices of the labelled (non-DontCare) objects."""
    record: dict
    """The manifest record so far (frame, depth source, ground plane or why there is none)."""
    ground: GroundPlane | None
    """The road plane, or None (the frame is written unchanged)."""
    regions: dict = field(default_factory=dict)
    """Estimated (or given) visible pixels of each labelled object, by label index."""
    occ: np.ndarray | None = None
    """(H, W) float32 occluder depth (see ``occluder_map``) or None."""
    points_sorted: np.ndarray | None = None
    """(N, 3) the scan's points a car could contain, sorted by x (``sort_points``), or None."""
    calibration: object = None
    """What the frame's real cars show (``augkit.augment.shading.calibrate_frame``), or None."""
    calibration_s: float = 0.0
    """Seconds :func:`prepare_scene` spent on ``calibration`` (for the render bench)."""
    support: SupportMap | None = None
    """The scan's support of footprints (``augkit.placement.support``), or None (no scan / off)."""
    eligible: list | None = None
    """Library indices a car may be drawn from in this frame (the heading prior excludes
    meshes whose viewpoint fits no prior heading in the image), and each one's headings."""
    mesh_headings: dict = field(default_factory=dict)
    heading_source: str | None = None
    position: PositionPrior | None = None
    """``--placement-prior labels``: the labelled vehicles' density over ROOT, or None (uniform)."""
    road: np.ndarray | None = None
    """(H, W) bool road mask (``--road-masks``), or None."""


def prepare_scene(
    frame,
    library,
    cfg: AugmentConfig,
    *,
    rng: np.random.Generator,
    scene_depth=None,
    depth_source: str = "none",
    input_mask=None,
    points_rect=None,
    vehicles=None,
) -> Scene:
    """Split ``rng`` into the frame's streams and compute what every try reads: the road
    plane (RANSAC on the ground stream), the labelled objects' regions, the occluder map,
    the sorted scan, the scan's support map, the heading and placement priors and the road
    mask (the fields of :class:`FrameInputs` as arguments; ``vehicles``: the
    :class:`augkit.placement.heading.DatasetVehicles` of ROOT for the ``dataset`` heading
    fallback and the ``labels`` placement prior, or None: none). numpy only: it can run on a
    reader thread while the previous frame renders."""
    W, H = frame.image_size
    P2 = frame.calib.P2
    pcfg = cfg.placement
    g_ground, g_place, g_noise = rng.spawn(3)
    lab = frame.labels
    real = np.nonzero(lab.type != "DontCare")[0]
    record = {
        "frame": frame.frame_id,
        "depth_source": depth_source,
        "cars": [],
        "rejected": [],
        "updated_labels": [],
        "ground": None,
    }
    if points_rect is None and frame.points_velo is not None:
        points_rect = frame.calib.velo_to_rect(frame.points_velo)
    ground = None
    if points_rect is not None:
        try:
            ground = fit_ground_plane(points_rect, rng=g_ground, exclude_boxes=lab.boxes[real], cfg=cfg.ground)
        except GroundPlaneError as e:
            record["ground_error"] = str(e)
    if ground is None and cfg.ground_height is not None:
        ground = GroundPlane.from_height(cfg.ground_height)
    if ground is None:
        why = record.get("ground_error") or "no velodyne scan"
        record.update(status="unchanged", reason=f"no ground plane ({why}; use --ground-height)", tries=0)
        return Scene(g_place, g_noise, real, record, None)
    record["ground"] = ground.to_json()
    regions, occ = scene_occlusion(
        lab, real, scene_depth, ground, P2, (W, H), input_mask=input_mask, clearance_m=pcfg.ground_clearance_m
    )
    points_sorted = (
        None
        if points_rect is None
        else sort_points(points_rect, pcfg, ground=ground, max_radius_m=library.max_bev_radius())
    )
    t_cal = time.perf_counter()
    calibration = calibrate_frame(frame.image, lab, P2, cfg.shading) if cfg.shading.active else None
    t_cal = time.perf_counter() - t_cal
    place = _placement_scene(frame, library, cfg, ground, points_rect, vehicles, record)
    return Scene(
        g_place,
        g_noise,
        real,
        record,
        ground,
        regions,
        occ,
        points_sorted,
        calibration=calibration,
        calibration_s=t_cal,
        **place,
    )


def _placement_scene(frame, library, cfg: AugmentConfig, ground, points_rect, vehicles, record) -> dict:
    """The support map, heading and placement priors and road mask of a frame (Scene fields);
    ``record["placement"]`` says what applies to the frame."""
    import math

    pcfg = cfg.placement
    W, H = frame.image_size
    lab = frame.labels
    info = {"heading_prior": pcfg.heading_prior, "placement_prior": pcfg.placement_prior}
    fov_deg = image_fov_deg(frame.calib.P2, (W, H))
    support = None
    if pcfg.support.mode == "none":
        info["support"] = "off (--support none)"
    elif points_rect is None or ground.source != "lidar":
        info["support"] = (
            "not tested: no velodyne scan"
            if points_rect is None
            else "not tested: no road plane from the scan (--ground-height)"
        )
    else:
        real = lab.type != "DontCare"
        support = SupportMap(
            points_rect, ground, scanner_origin(frame.calib), fov_deg, pcfg.support, labelled_boxes=lab.boxes[real]
        )
        info["support"] = "scan"
        info["support_map"] = support.summary()
    fov = tuple(math.radians(v) for v in fov_deg)
    hp = frame_heading_prior(
        pcfg.heading_prior, lab, vehicles, fov, spread_deg=pcfg.heading_spread_deg, perturb_deg=pcfg.max_perturb_deg
    )
    eligible, mesh_headings, excluded = list(range(len(library))), {}, []
    if hp is not None:
        eligible = []
        for i in range(len(library)):
            mh = hp.for_mesh(float(library.records[i].alpha))
            if mh is None:
                excluded.append(library.records[i].file)
            else:
                eligible.append(i)
                mesh_headings[i] = mh
        info["heading"] = hp.to_json()
        info["excluded_meshes"] = excluded
    elif pcfg.heading_prior != "none":
        info["heading"] = {"source": "none: no labelled vehicle in the frame or the dataset (uniform rays)"}
    position = None
    if pcfg.placement_prior == "labels":
        position = None if vehicles is None else PositionPrior.from_vehicles(vehicles)
        if position is None:
            info["placement_prior"] = "uniform: no labelled vehicle in the dataset"
    road = None
    if cfg.road_masks is not None:
        road = read_road_mask(cfg.road_masks, frame.frame_id, (W, H))
        info["road_mask_px"] = int(road.sum())
    record["placement"] = info
    return dict(
        support=support,
        eligible=eligible,
        mesh_headings=mesh_headings,
        heading_source=None if hp is None else hp.source,
        position=position,
        road=road,
    )


def read_road_mask(folder, frame_id: str, image_size) -> np.ndarray:
    """(H, W) bool road mask ``folder/NNNNNN.png`` (non-zero = road). Raises KittiFormatError
    naming the file when it is missing, unreadable or not the image's size."""
    from pathlib import Path

    path = Path(folder) / f"{frame_id}.png"
    if not path.is_file():
        raise KittiFormatError(path, "--road-masks has no mask for this frame")
    try:
        from PIL import Image

        with Image.open(path) as im:
            a = np.asarray(im)
    except Exception as e:  # PIL raises many types on a broken file
        raise KittiFormatError(path, f"road mask does not decode ({type(e).__name__})") from None
    if a.ndim == 3:
        a = a[..., :3].max(-1) if a.shape[2] >= 3 else a[..., 0]
    W, H = image_size
    if a.shape != (H, W):
        raise KittiFormatError(path, f"road mask is {a.shape[1]} x {a.shape[0]}, the image is {W} x {H}")
    return a != 0


def check_road_masks(folder, root, frame_ids) -> None:
    """Every frame's ``--road-masks`` file exists, is a well-formed image file and has its
    image's size, from the files' headers (no decoding): run before anything is written, so
    a bad mask of a late frame fails the run before its early frames are rendered. Raises
    KittiFormatError naming the first bad file."""
    check_frame_pngs(folder, root, frame_ids, option="--road-masks", missing="mask", noun="road mask")


def check_frame_pngs(folder, root, frame_ids, *, option: str, missing: str, noun: str) -> None:
    """Every frame's ``folder/NNNNNN.png`` (a per-frame input such as ``--road-masks`` or
    ``--depth``) exists, is a well-formed PNG and has its image's size, from the files' headers
    and chunk checksums (no decoding). Raises KittiFormatError naming the first bad file:
    ``"{option} has no {missing} for this frame"``, ``"{noun} does not decode"``,
    ``"{noun} is W x H, the image is W x H"``."""
    from pathlib import Path

    from PIL import Image

    folder, img_dir = Path(folder), Path(resolve_root(root)) / "image_2"
    no_mask = [f for f in frame_ids if not (folder / f"{f}.png").is_file()]
    if no_mask:
        raise KittiFormatError(
            folder / f"{no_mask[0]}.png",
            f"{option} has no {missing} for this frame"
            + (f" ({len(no_mask)} frames have none)" if len(no_mask) > 1 else ""),
        )
    for f in frame_ids:
        path = folder / f"{f}.png"
        try:
            with Image.open(path) as im:
                size = im.size
            with Image.open(path) as im:
                im.verify()  # chunk structure and checksums, without decoding
        except Exception as e:  # PIL raises many types on a broken file
            raise KittiFormatError(path, f"{noun} does not decode ({type(e).__name__})") from None
        with Image.open(img_dir / f"{f}.png") as im:
            W, H = im.size
        if size != (W, H):
            raise KittiFormatError(path, f"{noun} is {size[0]} x {size[1]}, the image is {W} x {H}")


# --------------------------------------------------------------------------------------
# Entry points: one frame, three modes
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FrameInputs:
    """The per-frame context of :func:`augment_frame`: the frame and what is known of its scene."""

    frame: object
    """:class:`augkit.kitti.Frame` (with ``points_velo`` when the scan exists)."""
    scene_depth: np.ndarray | None = None
    """(H, W) float32 metres (0 = unknown), or None."""
    depth_source: str = "none"
    """``"lidar"``, ``"given"`` or ``"none"``, for the record."""
    input_mask: np.ndarray | None = None
    """(H, W) int mask_2 of the input frame, or None (the visible pixels of labelled objects are
    then estimated from the depth map and their boxes)."""
    points_rect: np.ndarray | None = None
    """(N, 3) the scan in the rectified frame if the caller has it already."""


@dataclass(frozen=True, eq=False)
class Augmenter:
    """What every frame of a run shares: the settings, the mesh library and the renderer."""

    cfg: AugmentConfig
    library: object
    """:class:`augkit.augment.meshlib.MeshLibrary`."""
    renderer: object
    """:class:`augkit.render.Renderer` of the frames' size."""


class StepClock:
    """Seconds and counts per step, added into one plain dict: the ``timings`` dict that
    :func:`augkit.augment.dataset.process_frame` and the render benches read. Seconds:
    ``scene``, ``placement`` (ray sampling, rejection tests, the cars' meshes), ``render``
    (every GL pass), ``composite`` (depth test, exact tests, blend, depth, mask, labels),
    ``shading`` (with ``shading_blend`` of it, from ``shade_and_blend``) and
    ``shading_calibration`` (the scene's calibration, counted again here); counts ``renders``
    (joint renders) and ``renders_alone`` (renders of single cars for full silhouettes)."""

    def __init__(self, values: dict | None = None):
        self.values = {} if values is None else values

    def add(self, key: str, amount) -> None:
        self.values[key] = self.values.get(key, 0) + amount

    @contextmanager
    def timed(self, key: str):
        """Add the seconds the ``with`` block takes to ``key``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(key, time.perf_counter() - t0)


def augment_frame(
    inputs: FrameInputs,
    aug: Augmenter,
    *,
    rng: np.random.Generator | None = None,
    scene: Scene | None = None,
    placements: list[Placement] | None = None,
    timings: dict | None = None,
) -> AugmentedFrame:
    """Augment one frame with up to ``aug.cfg.num_cars`` library cars: the one dispatch of the
    three entry modes.

    * ``rng`` (this frame's generator, split into ground / placement / noise streams): the
      scene is prepared here (:func:`prepare_scene`), then cars are sampled
      (:func:`augment_sampled`);
    * ``scene``: :func:`prepare_scene` of this frame, run by the caller already (e.g. on a
      reader thread); cars are sampled from its streams and ``rng`` is not used;
    * ``placements`` (with ``rng`` or ``scene``): these cars, rendered as given: no sampling,
      no rejection or exact tests (:func:`augment_placed`; for tests and for re-creating a
      recorded frame).

    ``timings``: dict to which seconds spent (and render counts) are added, see :class:`StepClock`.
    """
    clock = StepClock(timings)
    if scene is None:
        if rng is None:
            raise TypeError("augment_frame needs rng (to prepare the scene) or a prepared scene")
        with clock.timed("scene"):
            scene = prepare_scene(
                inputs.frame,
                aug.library,
                aug.cfg,
                rng=rng,
                scene_depth=inputs.scene_depth,
                depth_source=inputs.depth_source,
                input_mask=inputs.input_mask,
                points_rect=inputs.points_rect,
            )
    if placements is None:
        return augment_sampled(inputs, aug, scene, clock)
    return augment_placed(inputs, aug, scene, placements, clock)


def augment_sampled(
    inputs: FrameInputs, aug: Augmenter, scene: Scene, clock: StepClock | None = None
) -> AugmentedFrame:
    """Entry mode *sampled*: cars drawn from the scene's placement stream, kept when they pass the
    rejection tests and, rendered, the exact tests (:func:`_place_and_test`)."""
    clock = StepClock() if clock is None else clock
    record = _new_record(scene)
    if scene.ground is None:
        return unchanged_frame(inputs.frame, inputs.scene_depth, record, inputs.input_mask)
    rendered, tries = _place_and_test(inputs.frame, aug, scene, record["rejected"], clock)
    return _finish(inputs, aug, scene, record, rendered, tries, clock)


def augment_placed(
    inputs: FrameInputs, aug: Augmenter, scene: Scene, placements: list[Placement], clock: StepClock | None = None
) -> AugmentedFrame:
    """Entry mode *placed*: ``placements`` rendered and composited as given (no tests; ``try`` 0)."""
    clock = StepClock() if clock is None else clock
    record = _new_record(scene)
    if scene.ground is None:
        return unchanged_frame(inputs.frame, inputs.scene_depth, record, inputs.input_mask)
    placed = Placed(tuple(placements), (0,) * len(placements))
    rendered = _render(placed, inputs.frame, aug, scene, clock) if placed.cars else None
    return _finish(inputs, aug, scene, record, rendered, 0, clock)


def _new_record(scene: Scene) -> dict:
    """The frame's manifest record: the scene's, with empty car / rejection / label-update lists."""
    return dict(scene.record, cars=[], rejected=[], updated_labels=[])


def _finish(
    inputs: FrameInputs,
    aug: Augmenter,
    scene: Scene,
    record: dict,
    rendered: Rendered | None,
    tries: int,
    clock: StepClock,
) -> AugmentedFrame:
    """The steps after the last render: full silhouettes -> composite -> labels (or the frame
    unchanged when no car is kept)."""
    frame, cfg = inputs.frame, aug.cfg
    record["tries"] = tries
    if rendered is None:
        why = "num_cars is 0" if cfg.num_cars == 0 else f"no car fits after {tries} tries"
        if cfg.num_cars and scene.eligible is not None and not scene.eligible:
            why = "no library mesh's viewpoint fits a prior heading in the image"
        record.update(status="unchanged", reason=why)
        return unchanged_frame(frame, inputs.scene_depth, record, inputs.input_mask)
    rendered = _with_full(rendered, aug, frame.calib.P2, clock)
    comp = _composite(inputs, aug, scene, rendered, clock)
    if comp.calibration is not None:
        record["shading"] = comp.calibration.to_json()
    with clock.timed("composite"):
        labels = _labels(inputs, aug.cfg, scene, rendered, comp.shading)
    record["updated_labels"].extend(labels.updated)
    record["cars"].extend(labels.cars)
    record.update(status="augmented", reason="")
    return AugmentedFrame(comp.image, comp.depth, labels.mask, labels.text, record, True, list(rendered.placed.cars))


# --------------------------------------------------------------------------------------
# place -> render -> exact tests
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Placed:
    """Cars placed in a frame: each one's :class:`Placement` and the try that drew it (0: given)."""

    cars: tuple
    tries: tuple


@dataclass(frozen=True, eq=False)
class Rendered:
    """One render of placed cars and its depth test against the scene (:func:`_render`)."""

    placed: Placed
    items: list
    """``(mesh, T_cam_from_obj)`` of each car, as given to the renderer."""
    layers: object
    """The renderer's layers (``color``, ``depth``, ``instance``, ``window``)."""
    visible: Visible
    """The cars' pixels in front of the scene's occluders."""
    full: tuple | None = None
    """Each car's in-image silhouette size ignoring the other new cars, or None (not counted yet)."""


@dataclass(eq=False)
class _Draws:
    """The sampling state of one frame (mutable; :func:`_place_and_test` only): the cars kept,
    the try that drew each, the library meshes in use and the tries spent."""

    cars: list = field(default_factory=list)
    try_of: list = field(default_factory=list)
    used: set = field(default_factory=set)
    tries: int = 0

    def placed(self) -> Placed:
        return Placed(tuple(self.cars), tuple(self.try_of))

    def drop(self, k: int) -> tuple[Placement, int]:
        self.used.discard(self.cars[k].mesh.index)
        return self.cars.pop(k), self.try_of.pop(k)


def _place_and_test(frame, aug: Augmenter, scene: Scene, rejected: list, clock: StepClock) -> tuple:
    """place -> render -> exact tests until ``num_cars`` cars pass them or the tries run out.

    A car an exact test fails is dropped (recorded in ``rejected``, as the rejection tests'
    failures are) and the others rendered again; the freed places are drawn again while tries
    are left. Returns ``(the last render of the cars kept or None, tries spent)``.
    """
    cfg, pcfg = aug.cfg, aug.cfg.placement
    draws = _Draws()
    rendered = None
    while True:
        with clock.timed("placement"):
            _draw_cars(draws, frame, aug, scene, rejected)
        if not draws.cars:
            break
        while draws.cars:
            # Full silhouettes are needed in the loop only for avoid's occluded fraction.
            rendered = _render(draws.placed(), frame, aug, scene, clock, with_full=pcfg.occlusion == "avoid")
            with clock.timed("composite"):
                why, bad = _exact_failure(rendered, scene.regions, cfg, frame.image_size)
            if bad < 0:
                break
            p, try_no = draws.drop(bad)
            rejected.append(_rejected(try_no, p, why))
        if len(draws.cars) >= cfg.num_cars or draws.tries >= pcfg.max_tries:
            break
    return (rendered if draws.cars else None), draws.tries


def _draw_cars(draws: _Draws, frame, aug: Augmenter, scene: Scene, rejected: list) -> None:
    """The place step: draw cars (a library mesh not in use where one is left, a placement) until
    ``num_cars`` are kept or the tries run out; a draw that fails a rejection test
    (:func:`check_placement`) goes to ``rejected``."""
    cfg, pcfg, library = aug.cfg, aug.cfg.placement, aug.library
    P2, size = frame.calib.P2, frame.image_size
    lab = frame.labels
    eligible = list(range(len(library))) if scene.eligible is None else scene.eligible
    while len(draws.cars) < cfg.num_cars and draws.tries < pcfg.max_tries and eligible:
        draws.tries += 1
        avail = [i for i in eligible if i not in draws.used] or list(eligible)
        idx = avail[int(scene.g_place.integers(len(avail)))]
        p = draw_placement(
            library.choice(idx),
            scene.ground,
            P2,
            size,
            pcfg,
            rng=scene.g_place,
            heading=scene.mesh_headings.get(idx),
            heading_source=scene.heading_source,
            position=scene.position,
        )
        reason = check_placement(
            p,
            labelled_boxes=lab.boxes[scene.real],
            labelled_box2d=lab.bbox[scene.real],
            placed=draws.cars,
            points_rect=scene.points_sorted,
            occluders=scene.occ,
            P2=P2,
            image_size=size,
            cfg=pcfg,
            support=scene.support,
            road_mask=scene.road,
        )
        if reason:
            rejected.append(_rejected(draws.tries, p, reason))
            continue
        draws.cars.append(p)
        draws.try_of.append(draws.tries)
        draws.used.add(idx)


def _render(
    placed: Placed, frame, aug: Augmenter, scene: Scene, clock: StepClock, *, with_full: bool = False
) -> Rendered:
    """The render step: the placed cars in one GL pass, depth-tested against the scene's occluders."""
    P2 = frame.calib.P2
    with clock.timed("placement"):  # the cars' meshes (read on their first use)
        items = [(aug.library.mesh(p.mesh.index), p.T_cam_from_obj) for p in placed.cars]
    with clock.timed("render"):
        layers = aug.renderer.render(items, P2)
    clock.add("renders", 1)
    with clock.timed("composite"):
        visible = visible_cars(layers, scene.occ, len(placed.cars), frame.image_size)
    rendered = Rendered(placed, items, layers, visible)
    return _with_full(rendered, aug, P2, clock) if with_full else rendered


def _with_full(rendered: Rendered, aug: Augmenter, P2, clock: StepClock) -> Rendered:
    """``rendered`` with each car's full silhouette counted (:func:`_full_counts`)."""
    if rendered.full is not None:
        return rendered
    with clock.timed("render"):  # renders of single cars (full silhouettes) are GL passes too
        full = _full_counts(rendered.placed.cars, rendered.items, rendered.layers, aug.renderer, P2, clock)
    return replace(rendered, full=tuple(full))


def _exact_failure(rendered: Rendered, regions: dict, cfg: AugmentConfig, image_size) -> tuple[str, int]:
    """The exact tests on a render: the first car that fails one, as ``(reason, index)``;
    ``("", -1)`` if none."""
    pcfg = cfg.placement
    vis, full = rendered.visible, rendered.full
    n_cars = len(rendered.placed.cars)
    for k in range(n_cars):
        n_vis, b = int(vis.counts[k]), vis.boxes[k]
        occ_frac = 0.0 if full is None else 1.0 - n_vis / max(full[k], 1)
        if n_vis < pcfg.min_visible_px:
            return f"exact: {n_vis} visible px < {pcfg.min_visible_px}", k
        if b[3] - b[1] < pcfg.min_height_px:
            return f"exact: visible height {b[3] - b[1]:.1f} px < {pcfg.min_height_px:g}", k
        if pcfg.occlusion == "avoid" and occ_frac > pcfg.avoid_max_occluded:
            return f"exact avoid: {occ_frac:.1%} occluded", k
    for j, reg in regions.items():
        n = reg.count
        hid = reg.hidden(vis.covered)
        if n == 0 or not hid.any():
            continue
        who = int(np.bincount(vis.ids[reg.rs, reg.cs][hid], minlength=n_cars + 1)[1:].argmax())
        if pcfg.occlusion == "avoid":
            return f"exact avoid: hides {int(hid.sum())} px of labelled object {j}", who
        if hid.sum() > cfg.max_hide_labelled * n:
            return f"exact: hides {hid.sum() / n:.0%} of labelled object {j}", who
    return "", -1


def _full_counts(cars, items, layers, renderer, P2, clock: StepClock | None = None) -> list[int]:
    """In-image silhouette size of each new car, ignoring the other new cars: the joint
    render's count unless another car that may be nearer (its nearest corner nearer than this
    car's farthest) has a 2D box coming within 3 px; then a render of the car alone."""
    out = []
    boxes = [p.box2d for p in cars]
    depths = [project(box_to_corners(p.box), P2)[1] for p in cars]
    for k in range(len(cars)):
        bk = boxes[k]
        alone = all(
            not (
                np.isfinite(b).all()
                and b[0] - 3 <= bk[2] + 3
                and bk[0] - 3 <= b[2] + 3
                and b[1] - 3 <= bk[3] + 3
                and bk[1] - 3 <= b[3] + 3
                and depths[j].min() < depths[k].max()
            )
            for j, b in enumerate(boxes)
            if j != k
        )
        if alone:
            out.append(int((layers.instance[layers.window] == k + 1).sum()))  # 0 outside the window
        else:
            one = renderer.render([items[k]], P2)
            out.append(int(np.count_nonzero(one.instance[one.window])))
            if clock is not None:
                clock.add("renders_alone", 1)
    return out


def _rejected(try_no: int, p: Placement, reason: str) -> dict:
    """A rejected try for the manifest (what was tried and why not; kept short: a frame may
    have dozens)."""
    j = p.to_json()
    return {
        "try": try_no,
        "mesh": j["mesh"],
        "box": j["box"],
        "alpha": j["alpha"],
        "perturb_deg": j["perturb_deg"],
        "reason": reason,
    }


# --------------------------------------------------------------------------------------
# composite -> labels
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Composited:
    """The composite step's result: the augmented image and depth, each car's shading record
    (``{}`` with shading off) and the frame's shading calibration (None: off)."""

    image: np.ndarray
    depth: np.ndarray
    shading: list
    calibration: object = None


def _composite(inputs: FrameInputs, aug: Augmenter, scene: Scene, rendered: Rendered, clock: StepClock) -> Composited:
    """The composite step: DontCare noise (``--dontcare-noise``), then the cars' visible pixels
    blended in, with shadows, light gain and edge blur when shading is on
    (:func:`augkit.augment.shading.shade_and_blend`), else the 1-pixel soft edge; the depth map."""
    frame, cfg = inputs.frame, aug.cfg
    lab, layers, vis = frame.labels, rendered.layers, rendered.visible
    with clock.timed("composite"):
        image = frame.image
        if cfg.dontcare_noise:
            image = fill_noise(image, lab.bbox[np.nonzero(lab.type == "DontCare")[0]], scene.g_noise)
    calibration = None
    if not cfg.shading.active:
        with clock.timed("composite"):
            out = blend_window(image, layers.color, vis.covered, vis.window)
            shading = [{} for _ in rendered.placed.cars]
    else:  # shadows, light gain, edge blur (augkit.augment.shading)
        with clock.timed("shading"):
            calibration = scene.calibration or calibrate_frame(frame.image, lab, frame.calib.P2, cfg.shading)
            out, shading = shade_and_blend(
                image,
                layers.color,
                vis.ids,
                vis.window,
                list(rendered.placed.cars),
                calibration=calibration,
                cfg=cfg.shading,
                ground=scene.ground,
                P2=frame.calib.P2,
                occ=scene.occ,
                scene_depth=inputs.scene_depth,
                labels=lab,
                library=aug.library,
                kitti_root=frame.root,
                depth=layers.depth,
                timings=clock.values,
            )
        clock.add("shading_calibration", scene.calibration_s)
    with clock.timed("composite"):
        depth = composite_depth(inputs.scene_depth, vis, layers.depth)
    return Composited(out, depth, shading, calibration)


@dataclass(frozen=True, eq=False)
class FrameLabels:
    """The labels step's result: the label_2 text, mask_2, and the manifest's ``cars`` and
    ``updated_labels`` entries."""

    text: str
    mask: np.ndarray
    cars: list
    updated: list


def _labels(inputs: FrameInputs, cfg: AugmentConfig, scene: Scene, rendered: Rendered, shading: list) -> FrameLabels:
    """The labels step: the labelled objects' lines with the occlusion (and, ``--bbox2d mask``,
    the 2D box) that the new cars change, one ``Car`` line per new car, and mask_2."""
    frame = inputs.frame
    lines = _label_lines(frame)
    if len(lines) != len(frame.labels):
        raise AssertionError(f"{frame.path('label_2')}: {len(lines)} lines but {len(frame.labels)} labels")
    updated = _hidden_label_updates(frame, lines, scene.regions, rendered.visible.covered, cfg)
    new, cars = _new_car_labels(rendered, scene, shading, len(lines), cfg)
    text = "".join(ln + "\n" for ln in lines) + format_labels(new)
    mask = frame_mask(
        frame.labels,
        inputs.scene_depth,
        scene.ground,
        frame.calib.P2,
        frame.image_size,
        input_mask=inputs.input_mask,
        regions=scene.regions,
        cars=rendered.visible,
        car_id_offset=len(lines),
    )
    return FrameLabels(text, mask, cars, updated)


def _hidden_label_updates(frame, lines: list[str], regions: dict, covered, cfg: AugmentConfig) -> list[dict]:
    """Edit in ``lines`` the labelled objects the new cars (``covered``) hide part of: their
    occlusion level, from their level and the part hidden, and with ``--bbox2d mask`` their
    2D box (the box of what is left); returns the manifest's ``updated_labels``."""
    lab, size = frame.labels, frame.image_size
    updated = []
    for j, reg in regions.items():
        hid = reg.hidden(covered)
        if not hid.any():
            continue
        before_occ, before_box = int(lab.occluded[j]), lab.bbox[j].copy()
        frac = float(hid.sum()) / float(reg.count)
        after_occ = before_occ
        if before_occ in _LEVEL_FRACTION:
            combined = 1.0 - (1.0 - _LEVEL_FRACTION[before_occ]) * (1.0 - frac)
            after_occ = max(before_occ, occlusion_level(combined, cfg.occlusion_thresholds))
        if cfg.bbox2d == "projected":  # KITTI keeps the projected box of an occluded object
            after_box = before_box
            lines[j] = _edit_line(lines[j], after_occ, None)
        else:
            after_box = box_after_hiding(before_box, covered, size)
            lines[j] = _edit_line(lines[j], after_occ, after_box)
        updated.append(
            {
                "label_index": j,
                "hidden_px": int(hid.sum()),
                "visible_px_before": reg.count,
                "occluded": [before_occ, after_occ],
                "bbox": [[round(float(v), 2) for v in before_box], [float(f"{v:.2f}") for v in after_box]],
            }
        )
    return updated


def _new_car_labels(rendered: Rendered, scene: Scene, shading: list, first_index: int, cfg: AugmentConfig) -> tuple:
    """The new cars' :class:`augkit.kitti.Labels` (occlusion from visible / full pixels,
    truncation, 2D box by ``cfg.bbox2d``) and their manifest ``cars`` entries (label lines from
    ``first_index``)."""
    cars, tries = rendered.placed.cars, rendered.placed.tries
    counts, boxes2d, full = rendered.visible.counts, rendered.visible.boxes, rendered.full
    n = len(cars)
    occl, trunc = np.zeros(n, np.int64), np.zeros(n)
    records = []
    for k, p in enumerate(cars):
        n_vis = int(counts[k])
        occ_frac = 1.0 - n_vis / max(full[k], 1)
        occl[k] = occlusion_level(occ_frac, cfg.occlusion_thresholds)
        trunc[k] = min(max(p.truncation, 0.0), 1.0)
        records.append(
            {
                **p.to_json(),
                "try": tries[k],
                "label_index": first_index + k,
                "visible_px": n_vis,
                "full_px": int(full[k]),
                "occluded_fraction": round(occ_frac, 6),
                "occluded": int(occl[k]),
                "truncated": round(float(trunc[k]), 2),
                "bbox": [float(f"{v:.2f}") for v in boxes2d[k]],
                "support": None if scene.support is None else scene.support.evaluate(p.box),
                **_shading_fields(shading[k]),
            }
        )
    boxes = np.stack([p.box for p in cars])
    label_2d = boxes2d
    if cfg.bbox2d == "projected":
        # p.box2d: corners_to_box2d of p.box as the label stores it (make_placement rounds the
        # box first), so a reader re-projecting the written 3D box gets the written 2D box.
        label_2d = np.stack([p.box2d for p in cars])
    new = Labels(
        np.array(["Car"] * n),
        trunc,
        occl,
        np.array([p.alpha for p in cars]),
        label_2d,
        boxes[:, 3:6],
        boxes[:, 0:3],
        boxes[:, 6],
    )
    return new, records


def _shading_fields(rec: dict) -> dict:
    """A car's shading record for the manifest (none with every shading step off: the old records)."""
    return {"shading": rec} if rec else {}


def occlusion_level(occluded_fraction: float, thresholds=(0.05, 0.5)) -> int:
    """KITTI occlusion level from the occluded fraction of an object's (in-image) silhouette:
    0 fully visible (``<= thresholds[0]``), 1 partly (``<= thresholds[1]``), 2 largely occluded."""
    if occluded_fraction <= thresholds[0]:
        return 0
    return 1 if occluded_fraction <= thresholds[1] else 2
