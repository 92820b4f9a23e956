"""``augkit train`` and ``augkit predict``: the compact ROI-10D trainer (augkit.train)."""

from __future__ import annotations

import click


@click.command("train")
@click.option(
    "--data",
    "data_roots",
    multiple=True,
    required=True,
    type=click.Path(file_okay=False),
    help="KITTI-layout root (image_2, calib, label_2; velodyne or depth_2 for depth). Repeat to mix, e.g. original "
    "+ augmented.",
)
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Run folder (checkpoint.pt, metrics.jsonl, loss_curve.png).",
)
@click.option(
    "--config",
    "config_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="JSON file overriding fields of the preset.",
)
@click.option(
    "--preset",
    type=click.Choice(["cpu_smoke", "paper_gpu"]),
    default="cpu_smoke",
    show_default=True,
    help="Base config (a 'preset' key in --config wins).",
)
@click.option("--max-iters", type=int, default=None, help="Override max_iters.")
@click.option("--seed", type=int, default=None, help="Override the seed (data order, augmentation, initialisation).")
@click.option(
    "--shapes",
    "shapes_files",
    multiple=True,
    type=click.Path(dir_okay=False),
    help="SHAPES.jsonl with shape latents for every --data root (ROOT/SHAPES.jsonl and a build-dataset root's "
    "inserted cars apply to their own root).",
)
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="torch CPU threads (1 is fastest on a shared, loaded CPU).",
)
@click.option("--resume", is_flag=True, help="Continue the run in --out from its checkpoint (same config).")
def train(data_roots, out_dir, config_file, preset, max_iters, seed, shapes_files, device, threads, resume) -> None:
    """Train the ROI-10D detector on one or more KITTI-layout roots."""
    from augkit.io import check_writable

    check_writable(out_dir)  # before the torch import and the data checks
    from augkit.train.config import load_config, override
    from augkit.train.trainer import train as run

    cfg = load_config(config_file, preset)
    extra = {k: v for k, v in (("max_iters", max_iters), ("seed", seed)) if v is not None}
    if extra:
        cfg = override(cfg, extra, "command line")
    s = run(list(data_roots), out_dir, cfg, device=device, resume=resume, shapes_files=shapes_files, threads=threads)
    click.echo(
        f"trained {s.iters} iterations on {s.frames} frames in {s.seconds:.1f} s; loss "
        f"{s.last.get('loss', float('nan')):.4f}, "
        f"mean corner error {s.last.get('lift_m', float('nan')):.3f} m; wrote {s.checkpoint}"
    )


@click.command("predict")
@click.option("--checkpoint", required=True, type=click.Path(dir_okay=False), help="checkpoint.pt of augkit train.")
@click.option(
    "--data",
    "data_root",
    required=True,
    type=click.Path(file_okay=False),
    help="KITTI-layout root (image_2 and calib needed).",
)
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Folder for NNNNNN.txt predictions (16 columns).",
)
@click.option("--frames", default=None, help="Comma-separated frame ids or a split file (default: all).")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="torch CPU threads (1 is fastest on a shared, loaded CPU).",
)
@click.option(
    "--oracle-lidar-depth",
    is_flag=True,
    help="ABLATION: replace the predicted depth by the frame's completed LIDAR (not a monocular result).",
)
def predict(checkpoint, data_root, out_dir, frames, device, threads, oracle_lidar_depth) -> None:
    """Detect cars in 3D from the image alone; write KITTI prediction files for augkit evaluate."""
    from augkit.io import check_writable

    check_writable(out_dir)
    import torch

    from augkit.train.infer import predict as run

    torch.set_num_threads(threads)
    from augkit.kitti import parse_frame_ids

    ids = parse_frame_ids(frames)
    s = run(checkpoint, data_root, out_dir, frames=ids, device=device, oracle_lidar_depth=oracle_lidar_depth)
    tag = " (ORACLE LIDAR DEPTH ablation)" if oracle_lidar_depth else ""
    click.echo(
        f"{s.frames} frames, {s.detections} detections in {s.seconds:.1f} s ({s.frames / max(s.seconds, 1e-9):.2f} "
        f"img/s){tag}; wrote {s.out_dir}"
    )


def register(group: click.Group) -> None:
    """Add ``train`` and ``predict`` to the ``augkit`` group."""
    group.add_command(train)
    group.add_command(predict)
