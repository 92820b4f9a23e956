"""``augkit evaluate``: the official KITTI object protocol (2D, AOS, BEV, 3D; R11 and R40)."""

from __future__ import annotations

import click


@click.command("evaluate")
@click.option("--gt", "gt_dir", required=True, type=click.Path(file_okay=False), help="Ground-truth label_2 directory.")
@click.option(
    "--pred",
    "pred_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Prediction directory (16 columns, score last); a missing file = no detections.",
)
@click.option(
    "--split",
    "split_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Frame ids to evaluate, one per line (default: every file in --gt).",
)
@click.option("--classes", default="Car", show_default=True, help="Comma-separated: Car, Pedestrian, Cyclist.")
@click.option(
    "--allow-no-predictions",
    is_flag=True,
    help="Accept a --pred folder with no file for any frame (all AP 0); refused by default.",
)
@click.option("--json", "json_out", type=click.Path(dir_okay=False), default=None, help="Write the AP table as JSON.")
@click.option(
    "--plot",
    "plot_png",
    type=click.Path(dir_okay=False),
    default=None,
    help="PNG of recall (BEV IoU > 0.5) per depth / orientation bin over the GT distribution, first class.",
)
def evaluate(
    gt_dir: str,
    pred_dir: str,
    split_file: str | None,
    classes: str,
    allow_no_predictions: bool,
    json_out: str | None,
    plot_png: str | None,
) -> None:
    """Evaluate KITTI-format predictions: 2D bbox, AOS, BEV and 3D AP in percent."""
    import json
    import re
    import time

    from augkit.eval import (
        EvaluationError,
        evaluate_labels,
        format_table,
        plot_recall,
        read_eval_labels,
        recall_by_bins,
    )
    from augkit.io import atomic_write_text
    from augkit.kitti import read_split

    names = [c.strip() for c in classes.split(",") if c.strip()]
    if not names:
        raise EvaluationError(f"--classes names no class, got {classes!r}")
    t0 = time.perf_counter()
    ids = read_split(split_file) if split_file else None
    gt, pred, missing = read_eval_labels(gt_dir, pred_dir, ids, allow_no_predictions=allow_no_predictions)
    results = evaluate_labels(gt, pred, names)
    bins = recall_by_bins(gt, pred, cls=names[0]) if plot_png else None
    elapsed = time.perf_counter() - t0

    click.echo(format_table(results))
    if json_out:
        text = json.dumps(results, indent=2)
        # [easy, moderate, hard] on one line each.
        text = re.sub(
            r"\[\s+([^\[\]]*?)\s+\]", lambda m: "[" + ", ".join(m.group(1).split(",\n")).replace(" ", "") + "]", text
        )
        atomic_write_text(json_out, text + "\n")
    if plot_png:
        plot_recall(
            bins, plot_png, title=f"{names[0]} (moderate): recall at BEV IoU > 0.5 vs. ground-truth distribution"
        )
    c = names[0]
    wrote = "".join(f"; wrote {p}" for p in (json_out, plot_png) if p)
    click.echo(
        f"{len(gt)} frames ({len(missing)} without predictions) in {elapsed:.2f} s; "
        f"{c} moderate 3D AP R40 strict {results[c]['strict']['R40']['3d'][1]:.2f}, "
        f"loose {results[c]['loose']['R40']['3d'][1]:.2f}{wrote}"
    )


def register(group: click.Group) -> None:
    """Add ``evaluate`` to the ``augkit`` group."""
    group.add_command(evaluate)
