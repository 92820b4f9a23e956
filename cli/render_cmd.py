"""``augkit render`` and ``augkit build-dataset``: synthetic-augmented KITTI sets (ROI-10D section 3.4)."""

from __future__ import annotations

import os

import click

from cli.options import cli_executor, context_options, executor_options, kitti_option


def _quiet_blas() -> None:
    # numpy's BLAS starts a thread per core for every small matrix product (points @ R.T);
    # on a shared machine those threads spin against the render workers and slow the small
    # products down by orders of magnitude. The user's own setting wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _depth_range(s: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in s.split(","))
    except ValueError:
        raise click.BadParameter(f"expected NEAR,FAR in metres, got {s!r}") from None
    return lo, hi


def _mesh_quality(ctx, param, value) -> float:
    """``--min-mesh-quality``: a number in [0, 1], or ``none`` (= 0, every mesh)."""
    if value is None:
        return 0.5
    if str(value).strip().lower() == "none":
        return 0.0
    try:
        q = float(value)
    except ValueError:
        raise click.BadParameter(f"expected a number in [0, 1] or 'none', got {value!r}") from None
    if not 0.0 <= q <= 1.0:
        raise click.BadParameter(f"expected a number in [0, 1] or 'none', got {value!r}")
    return q


def _config():
    """The :class:`augkit.augment.AugmentConfig` of the running command's placement and label
    options (:data:`_common`, read from the click context) and shading options."""
    from augkit.augment import AugmentConfig
    from augkit.errors import RenderError
    from augkit.placement import PlacementConfig, SupportConfig

    p = click.get_current_context().params
    try:
        return AugmentConfig(
            num_cars=p["num_cars"],
            ground_height=p["ground_height"],
            dontcare_noise=p["dontcare_noise"],
            bbox2d=p["bbox2d"],
            shading=_shading_config(),
            min_mesh_quality=p["min_mesh_quality"],
            road_masks=p["road_masks"],
            placement=PlacementConfig(
                occlusion=p["occlusion"],
                max_tries=p["max_tries"],
                heading_prior=p["heading_prior"],
                placement_prior=p["placement_prior"],
                support=SupportConfig(mode=p["support"]),
                depth_range=_depth_range(p["depth_range"]),
                max_magnification=p["max_magnification"] or None,
            ),
        )
    except (ValueError, click.BadParameter) as e:
        raise RenderError(str(e)) from None


def _check_out(kitti_root, out_dir) -> None:
    """OUT outside ROOT and writable, before any frame is read (the input is never touched)."""
    from pathlib import Path

    from augkit.augment.dataset import check_out_dir
    from augkit.io import check_writable
    from augkit.kitti import resolve_root

    check_out_dir(resolve_root(kitti_root), Path(out_dir))
    check_writable(out_dir)


def _summary(s, what: str) -> str:
    n_new = s.n_frames - s.n_done_before
    rate = f" ({n_new / max(s.seconds, 1e-9):.2f} frames/s)" if n_new else ""
    tail = "" if s.complete else "; manifest.jsonl and ImageSets/train.txt follow when every shard is done"
    return (
        f"{what}: {s.n_frames} frames ({s.n_augmented} augmented, {s.n_unchanged} unchanged, {s.n_cars} new cars; "
        f"{s.n_done_before} done before) in {s.seconds:.1f} s{rate}; wrote {s.out}{tail}"
    )


_common = [
    click.option(
        "--num-cars", type=click.IntRange(min=0), default=3, show_default=True, help="Cars per frame (where they fit)."
    ),
    click.option("--seed", type=int, default=0, show_default=True, help="Seed (frame f uses default_rng([seed, f]))."),
    click.option(
        "--workers",
        type=click.IntRange(min=1),
        default=1,
        show_default=True,
        help="Spawned processes, one GL context each; output bytes do not depend on it.",
    ),
    click.option("--frames", default=None, help="Comma-separated frame ids or a split file (default: every frame)."),
    click.option(
        "--occlusion",
        type=click.Choice(["allow", "avoid"]),
        default="allow",
        show_default=True,
        help="allow: render occlusion exactly; avoid: reject occluded / occluding placements (the paper).",
    ),
    click.option("--preview", is_flag=True, help="Write OUT/preview/: before / after PNGs and a histogram PNG."),
    click.option(
        "--ground-height",
        type=float,
        default=None,
        help="Camera height over a level road (m) for frames without velodyne (default: leave them unchanged).",
    ),
    click.option("--dontcare-noise", is_flag=True, help="Fill DontCare regions with noise (the paper's supplement)."),
    click.option(
        "--max-tries", type=click.IntRange(min=1), default=200, show_default=True, help="Placement tries per frame."
    ),
    click.option("--depth-range", default="5,45", show_default=True, help="NEAR,FAR depth of placed cars, m."),
    click.option(
        "--max-magnification",
        type=click.FloatRange(min=0.0),
        default=2.0,
        show_default=True,
        help="Place a car no nearer than its source depth / this (its texture would blur); 0: no limit (the paper).",
    ),
    click.option(
        "--min-mesh-quality",
        default="0.5",
        show_default=True,
        callback=_mesh_quality,
        help="Draw only library meshes whose quality score (index.jsonl 'quality.score', docs/texture.md) "
        "is at least this; 0 or none: every mesh.",
    ),
    click.option(
        "--heading-prior",
        type=click.Choice(["labels", "dataset", "none"]),
        default="labels",
        show_default=True,
        help="Heading of inserted cars: the frame's labelled vehicles (the dataset's where it has none), "
        "the dataset's by position, or none (the paper's uniform rays); docs/placement.md.",
    ),
    click.option(
        "--placement-prior",
        type=click.Choice(["uniform", "labels"]),
        default="uniform",
        show_default=True,
        help="Depth / azimuth of the ray: uniform (the paper) or the density of ROOT's labelled vehicles.",
    ),
    click.option(
        "--support",
        type=click.Choice(["scan", "none"]),
        default="scan",
        show_default=True,
        help="scan: a car stands only on road the LIDAR saw free (docs/placement.md); none: no such test.",
    ),
    click.option(
        "--road-masks",
        type=click.Path(file_okay=False),
        default=None,
        help="Per-frame road masks DIR/NNNNNN.png (non-zero = road): footprints must project onto them.",
    ),
    click.option(
        "--bbox2d",
        type=click.Choice(["mask", "projected"]),
        default="projected",
        show_default=True,
        help="Label 2D boxes: the projected 3D box clipped to the image (KITTI's own convention; hidden "
        "real objects keep theirs), or the box of the visible mask.",
    ),
]


#: ``--shadow``, ``--light-match`` and ``--sharpness-match`` (docs/realism.md); :func:`_config`
#: reads them with :func:`_shading_config`.
_shading_options = context_options(
    click.option(
        "--shadow",
        type=click.Choice(["calibrated", "default", "none"]),
        default="calibrated",
        show_default=True,
        help="Contact shadow under new cars: strength from the frame's real cars, the default "
        "strength, or none (the image of earlier versions).",
    ),
    click.option(
        "--light-match/--no-light-match",
        default=True,
        show_default=True,
        help="Scale each new car's colour by the road brightness at its new spot over its source's.",
    ),
    click.option(
        "--sharpness-match/--no-sharpness-match",
        default=True,
        show_default=True,
        help="Blur each new car's edge to the frame's edge sharpness.",
    ),
)


def _shading_config():
    """The :class:`augkit.augment.shading.ShadingConfig` of the running command's options."""
    from augkit.augment.shading import ShadingConfig

    ctx = click.get_current_context(silent=True)
    p = {} if ctx is None else ctx.params
    return ShadingConfig(
        shadow=p.get("shadow", "calibrated"),
        light_match=p.get("light_match", True),
        sharpness_match=p.get("sharpness_match", True),
    )


#: ``--lidar`` and ``--planes`` (docs/lidar.md); the command reads them with :func:`_lidar_kwargs`.
_lidar_options = context_options(
    click.option(
        "--lidar",
        type=click.Choice(["resim", "copy"]),
        default="resim",
        show_default=True,
        help="velodyne/: resim: the scan sees the new cars (points moved onto them, hidden ones "
        "removed, new returns; docs/lidar.md); copy: the input's bytes.",
    ),
    click.option(
        "--planes",
        is_flag=True,
        help="Write training/planes/NNNNNN.txt: the frame's road plane (KITTI / OpenPCDet format).",
    ),
)


def _lidar_kwargs() -> dict:
    from augkit.augment.lidar import LidarConfig

    p = click.get_current_context().params
    return {"lidar": LidarConfig(mode=p["lidar"]), "planes": bool(p["planes"])}


#: The options render and build-dataset share: ``--seed``, ``--workers``, ``--frames`` and
#: ``--preview`` reach the command's function; the others :func:`_config` reads.
_with_common = context_options(*_common, passed=("seed", "workers", "frames", "preview"))


@click.command("render")
@kitti_option()
@click.option(
    "--meshes",
    "meshlib",
    required=True,
    type=click.Path(file_okay=False),
    help="Mesh library (index.jsonl + GLBs) written by `augkit extract-meshes`.",
)
@click.option(
    "--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output root (outside --kitti)."
)
@click.option("--shard", default=None, help="K/N: do shard K of N (1 <= K <= N) of the sorted frames.")
@click.option(
    "--depth",
    "depth_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Scene depth maps (KITTI depth PNGs NNNNNN.png) instead of LIDAR completion.",
)
@_shading_options
@_lidar_options
@executor_options
@_with_common
def render(kitti_root, meshlib, out_dir, shard, depth_dir, seed, workers, frames, preview) -> None:
    """Insert up to --num-cars library cars per frame: images, labels, depth_2, mask_2, manifest."""
    _quiet_blas()
    _check_out(kitti_root, out_dir)
    from augkit.augment import render_dataset
    from augkit.kitti import parse_frame_ids
    from augkit.pipeline.runner import parse_shard

    k, n = parse_shard(shard)
    cfg = _config()
    ids = parse_frame_ids(frames)
    s = render_dataset(
        kitti_root,
        meshlib,
        out_dir,
        cfg=cfg,
        seed=seed,
        workers=workers,
        shard=(k, n),
        frames=ids,
        depth_dir=depth_dir,
        preview=preview,
        executor=cli_executor(workers),
        **_lidar_kwargs(),
    )
    click.echo(_summary(s, "render"))
    from augkit.augment.meshlib import MeshLibrary

    note = MeshLibrary(meshlib, cfg.min_mesh_quality).ungraded_message()
    if note:  # after the run: a failing run's stderr stays its one error line
        click.echo(f"augkit: warning: {note}", err=True)


@click.command("build-dataset")
@kitti_option()
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Output: OUT/SHAPES.jsonl, OUT/MESHLIB/, and the augmented set OUT/training, OUT/ImageSets.",
)
@click.option(
    "--shape-space",
    "space_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Shape space (default: the bundled one).",
)
@_shading_options
@_lidar_options
@executor_options
@_with_common
def build_dataset_cmd(kitti_root, out_dir, space_path, seed, workers, frames, preview) -> None:
    """annotate-shapes -> extract-meshes -> render in one go, reusing what OUT already holds."""
    _quiet_blas()  # (build_dataset resolves --kitti and checks --out, once, before any stage)
    from augkit.build import build_dataset
    from augkit.kitti import parse_frame_ids

    cfg = _config()
    ids = parse_frame_ids(frames)
    s = build_dataset(
        kitti_root,
        out_dir,
        cfg=cfg,
        seed=seed,
        workers=workers,
        frames=ids,
        space_path=space_path,
        preview=preview,
        echo=lambda m: click.echo(m, err=True),
        executor=cli_executor(workers),
        **_lidar_kwargs(),
    )
    click.echo(_summary(s, "build-dataset"))


def register(group: click.Group) -> None:
    """Add ``render`` and ``build-dataset`` to the ``augkit`` group."""
    group.add_command(render)
    group.add_command(build_dataset_cmd)
