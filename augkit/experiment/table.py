"""The ablation's table (JSON + Markdown) and its recall figure, from the runs' evaluations.

``table.json``::

    {"class": "Car", "settings": {...}, "seeds": [0, 1, 2],
     "ap": {ARM: {"strict"|"loose": {"R11"|"R40": {"bbox"|"aos"|"bev"|"3d":
            {"easy"|"moderate"|"hard": {"mean": m, "spread": s, "per_seed": [..]}}}}}},
     "recall": {ARM: {"depth"|"orientation": {"edges": [..], "labels": [..], "n_gt": [..],
                "recall_mean": [..], "recall_per_seed": [[..], ..]}}}}

AP in percent (augkit.eval, the official protocol: strict = the official IoU 0.7 for cars, loose
= 0.5); ``spread`` is the sample standard deviation over the seeds (null for one seed); an AOS
that the devkit skips is null. ``table.md`` leads with the paper's layout (ROI-10D Table 3:
rows = arms, columns = BEV AP then 3D AP, easy / moderate / hard, IoU 0.7), R11 as the paper
(2019) reported it, then R40, then every metric at both IoU sets.
"""

from __future__ import annotations

import json
import os
import re
import warnings

import numpy as np

from augkit.eval.kitti_eval import DIFFICULTIES
from augkit.io import atomic_path, atomic_write_text

__all__ = ["aggregate", "plot_arms_recall", "table_markdown", "write_table"]

METRICS = ("bbox", "aos", "bev", "3d")
METRIC_NAMES = {"bbox": "2D", "aos": "AOS", "bev": "BEV", "3d": "3D"}
IOU_SETS = {"strict": "IoU 0.7 (official)", "loose": "BEV / 3D IoU 0.5 (2D and AOS 0.7)"}
RECALL_SETS = ("R11", "R40")


def _stat(values: list) -> dict:
    vals = [v for v in values if v is not None]
    if len(vals) != len(values) or not vals:  # the devkit skipped it in some run
        return {"mean": None, "spread": None, "per_seed": values}
    a = np.asarray(vals, dtype=np.float64)
    return {
        "mean": round(float(a.mean()), 4),
        "spread": round(float(a.std(ddof=1)), 4) if len(a) > 1 else None,
        "per_seed": [round(float(v), 4) for v in vals],
    }


def aggregate(evals: dict, cls: str = "Car") -> tuple[dict, dict]:
    """``evals[arm][seed] = {"ap": evaluate_labels(...)[cls], "recall": {key: RecallBins-as-dict}}`` ->
    (ap table, recall table), both keyed by arm in the order given."""
    ap, rec = {}, {}
    for arm, by_seed in evals.items():
        seeds = sorted(by_seed)
        ap[arm] = {
            s: {
                r: {
                    m: {d: _stat([by_seed[k]["ap"][s][r][m][i] for k in seeds]) for i, d in enumerate(DIFFICULTIES)}
                    for m in METRICS
                }
                for r in RECALL_SETS
            }
            for s in IOU_SETS
        }
        rec[arm] = {}
        for key in ("depth", "orientation"):
            first = by_seed[seeds[0]]["recall"][key]
            per = [by_seed[k]["recall"][key]["recall"] for k in seeds]
            mean = [
                None if any(p[b] is None for p in per) else round(float(np.mean([p[b] for p in per])), 4)
                for b in range(len(first["n_gt"]))
            ]
            rec[arm][key] = {
                "edges": first["edges"],
                "labels": first["labels"],
                "quantity": first["quantity"],
                "n_gt": first["n_gt"],
                "recall_mean": mean,
                "recall_per_seed": per,
            }
    return ap, rec


def _cell(st: dict) -> str:
    if st["mean"] is None:
        return "–"
    return f"{st['mean']:.2f}" if st["spread"] is None else f"{st['mean']:.2f} ± {st['spread']:.2f}"


def table_markdown(table: dict) -> str:
    """The Markdown of ``table.json``'s content (see the module docstring)."""
    ap, s = table["ap"], table["settings"]
    n = len(table["seeds"])
    spread = (
        f"mean ± sample standard deviation over {n} seeds ({', '.join(map(str, table['seeds']))})"
        if n > 1
        else f"one seed ({table['seeds'][0]}): no spread"
    )
    title = (
        f"# Ablation: {table['class']} on the {s['split']['name']} split "
        f"({s['split']['n_train']} train / {s['split']['n_val']} val frames)"
    )
    intro = (
        f"Preset `{s['preset']}`, {s['max_iters']} iterations per run, device `{s['device']}`; augmented set: "
        f"up to {s['num_cars']} cars per train frame from a mesh library of the train frames. AP in percent "
        f"(official KITTI protocol, augkit.eval), {spread}."
    )
    lines = [title, "", intro, ""]

    def paper_table(r):
        head = "| Arm | BEV Easy | BEV Moderate | BEV Hard | 3D Easy | 3D Moderate | 3D Hard |"
        rows = [head, "|" + "---|" * 7]
        for arm, t in ap.items():
            cells = [_cell(t["strict"][r][m][d]) for m in ("bev", "3d") for d in DIFFICULTIES]
            rows.append(f"| {arm} | " + " | ".join(cells) + " |")
        return rows

    lines += [
        "## BEV / 3D AP at IoU 0.7, R11 (the layout of ROI-10D Table 3)",
        "",
        *paper_table("R11"),
        "",
        "## BEV / 3D AP at IoU 0.7, R40",
        "",
        *paper_table("R40"),
        "",
    ]
    for r in RECALL_SETS:
        for iou, name in IOU_SETS.items():
            lines += [
                f"## All metrics, {name}, {r}",
                "",
                "| Arm | "
                + " | ".join(f"{METRIC_NAMES[m]} {d[0].upper()}" for m in METRICS for d in DIFFICULTIES)
                + " |",
                "|" + "---|" * (1 + len(METRICS) * len(DIFFICULTIES)),
            ]
            for arm, t in ap.items():
                lines.append(
                    f"| {arm} | " + " | ".join(_cell(t[iou][r][m][d]) for m in METRICS for d in DIFFICULTIES) + " |"
                )
            lines.append("")
    lines += [
        (
            "Recall per depth and orientation bin (every labelled val car, BEV IoU > 0.5): `recall.png`; "
            "every run's config, commit and data hashes: `runs.jsonl`."
        ),
        "",
    ]
    return "\n".join(lines)


def write_table(exp_dir, table: dict) -> None:
    """``EXP/table.json`` and ``EXP/table.md``, atomically."""
    text = json.dumps(table, indent=1, sort_keys=False, ensure_ascii=False)
    text = re.sub(
        r"\[\s+([^\[\]{}]*?)\s+\]", lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text
    )
    atomic_write_text(os.path.join(exp_dir, "table.json"), text + "\n")
    atomic_write_text(os.path.join(exp_dir, "table.md"), table_markdown(table))


def plot_arms_recall(recall: dict, path, *, title: str = "") -> None:
    """One PNG, two panels (depth, orientation): the ground-truth share per bin (bars) and each arm's
    recall (mean over seeds, a line; the seeds' range shaded)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.4), dpi=110, layout="constrained")
    axes = fig.subplots(1, 2)
    colours = {"baseline": "#7f8c8d", "lifting": "#2e86c1", "lifting+synthetic": "#c0392b"}
    handles = []
    for ax, key in zip(axes, ("depth", "orientation")):
        first = next(iter(recall.values()))[key]
        x = np.arange(len(first["n_gt"]))
        n_gt = np.asarray(first["n_gt"], dtype=np.float64)
        share = 100.0 * n_gt / max(n_gt.sum(), 1.0)
        ax_gt = ax.twinx()
        ax.set_zorder(ax_gt.get_zorder() + 1)
        ax.patch.set_visible(False)
        bars = ax_gt.bar(x, share, width=0.8, color="#dfe5ec", edgecolor="#8c9bb0", label="val ground-truth share")
        for xi, c in zip(x, first["n_gt"]):
            ax_gt.text(xi, 0.5, str(int(c)), ha="center", va="bottom", fontsize=7, color="#4a5a70")
        ax_gt.set_ylim(0, max(float(share.max()) * 1.25, 1.0))
        ax_gt.set_ylabel("share of val ground truth [%]", color="#4a5a70")
        lines = []
        for arm, r in recall.items():
            per = np.array(
                [[np.nan if v is None else v for v in p] for p in r[key]["recall_per_seed"]], dtype=np.float64
            )
            with warnings.catch_warnings():  # a bin without ground truth is NaN in every seed
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, lo, hi = (100.0 * f(per, 0) for f in (np.nanmean, np.nanmin, np.nanmax))
            c = colours.get(arm)
            (ln,) = ax.plot(x, mean, "-o", color=c, lw=2, ms=4, label=f"{arm} (recall, mean over {len(per)} seeds)")
            if len(per) > 1:
                ax.fill_between(x, lo, hi, color=c, alpha=0.15, lw=0)
            lines.append(ln)
        ax.set_ylim(0, 105)
        ax.set_ylabel("recall at BEV IoU > 0.5 [%]")
        ax.set_xticks(x)
        ax.set_xticklabels(first["labels"], rotation=45 if len(x) > 9 else 0, fontsize=8)
        ax.set_xlabel(first["quantity"])
        ax.grid(axis="y", alpha=0.3)
        ax.set_title(f"{'Depth' if key == 'depth' else 'Orientation'}: {int(n_gt.sum())} val cars", fontsize=10)
        handles = lines + [bars]
    fig.legend(
        handles, [h.get_label() for h in handles], loc="outside lower center", ncols=4, fontsize=8, frameon=False
    )
    if title:
        fig.suptitle(title, fontsize=11)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
