"""``augkit inspect``."""

from __future__ import annotations

from pathlib import Path

import click

#: What OpenCV's imwrite writes without extra codecs.
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@click.command("inspect")
@click.argument("root", type=click.Path(file_okay=False, exists=True), required=False)
@click.option("--frame", "frame_id", required=True, help="Frame id, e.g. 000008.")
@click.option("--out", "out_png", required=True, type=click.Path(dir_okay=False), help="PNG to write.")
def inspect(root: str, frame_id: str, out_png: str) -> None:
    """Draw a frame's label boxes and LIDAR points on the image and in bird's-eye view.

    ROOT is a KITTI object root (holding ``training/``) or ``training/`` itself; default: the
    bundled sample frames (000000 000001 000002 000004 000008).
    """
    import numpy as np

    from augkit.kitti import load_frame, write_image
    from augkit.resources import bundled_kitti_root
    from augkit.viz.inspect import render_inspect

    if Path(out_png).suffix.lower() not in _IMAGE_SUFFIXES:
        raise click.BadParameter(
            f"expected an image file name ({', '.join(_IMAGE_SUFFIXES)}), got {out_png!r}", param_hint="'--out'"
        )
    if root is None:
        root = str(bundled_kitti_root())
    frame = load_frame(root, frame_id)
    pic = render_inspect(frame)
    write_image(out_png, np.ascontiguousarray(pic[:, :, ::-1]))
    n = 0 if frame.points_velo is None else len(frame.points_velo)
    click.echo(f"{out_png}: frame {frame.frame_id}, {len(frame.labels)} objects, {n} points")
