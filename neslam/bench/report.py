"""results.json, results.md and the plots of a benchmark run (all written atomically)."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from neslam.io_utils import atomic_write_bytes, atomic_write_text, write_json_atomic

# (key, header, format) of the main table
COLUMNS = [
    ("method", "method", "{}"),
    ("ate_rmse_cm", "ATE RMSE [cm]", "{:.2f}"),
    ("ate_mean_cm", "ATE mean [cm]", "{:.2f}"),
    ("ate_median_cm", "ATE median [cm]", "{:.2f}"),
    ("rpe_trans_cm", "RPE-30 t [cm]", "{:.2f}"),
    ("rpe_rot_deg", "RPE-30 R [deg]", "{:.2f}"),
    ("acc_cm", "Acc [cm]", "{:.2f}"),
    ("comp_cm", "Comp [cm]", "{:.2f}"),
    ("comp_ratio", "Comp-ratio [%]", "{:.1f}"),
    ("depth_l1_cm", "Depth L1 [cm]", "{:.2f}"),
    ("psnr", "PSNR [dB]", "{:.2f}"),
    ("frames_lost", "lost", "{}"),
    ("registration_rate", "registered", "{:.0%}"),
    ("s_per_frame", "s/frame", "{:.3f}"),
    ("time_ratio", "time ratio", "{:.2f}"),
    ("peak_rss_mb", "peak RSS [MB]", "{:.0f}"),
]
SEED_COLUMN = ("seed", "seed", "{}")  # after "method", when the rows have several seeds


def _fmt(row: dict, key: str, fmt: str) -> str:
    v = row.get(key)
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if key == "s_per_frame" and row.get("track_s_per_frame_std") is not None:
        return f"{v:.3f} (±{row['track_s_per_frame_std']:.3f})"
    if key == "registration_rate" and row.get("submitted"):
        return f"{v:.0%} ({row['registered']}/{row['submitted']})"
    return fmt.format(v)


def status_text(row: dict) -> str:
    """The row's status plus warnings a reader must see next to its numbers."""
    parts = [row["status"]]
    if row.get("nothing_tracked"):
        parts.append(f"not tracked: ATE >= 90% of a motionless camera's "
                     f"({row.get('static_ate_cm', float('nan')):.2f} cm)")
    rate = row.get("registration_rate")
    if rate is not None and rate < 0.5:
        parts.append(f"only {row.get('registered')}/{row.get('submitted')} frames registered: "
                     "ATE not comparable")
    return "; ".join(parts)


def row_seeds(rows: list[dict]) -> list[int]:
    """The distinct seeds of the rows, in order of appearance (skipped rows have none)."""
    return list(dict.fromkeys(r["seed"] for r in rows if r.get("seed") is not None))


def _header(columns, rpe_delta: int, last: str) -> list[str]:
    heads = [h.replace("RPE-30", f"RPE-{rpe_delta}") for _, h, _ in columns]
    return ["| " + " | ".join(heads) + f" | {last} |", "|" + "---|" * (len(columns) + 1)]


def markdown_table(rows: list[dict], rpe_delta: int = 30) -> str:
    """One line per run; a seed column only when the rows have several seeds."""
    columns = COLUMNS[:1] + [SEED_COLUMN] + COLUMNS[1:] if len(row_seeds(rows)) > 1 else COLUMNS
    lines = _header(columns, rpe_delta, "status")
    for r in rows:
        cells = [_fmt(r, k, f) for k, _, f in columns]
        lines.append("| " + " | ".join(cells) + f" | {status_text(r)} |")
    return "\n".join(lines)


# --- several seeds: mean ± std per (dataset, method) ----------------------------------------
def _finite(v) -> bool:
    """A number to average: not None, a flag, a string or NaN (JSON's null for a NaN)."""
    return (isinstance(v, (int, float, np.number)) and not isinstance(v, bool)
            and math.isfinite(float(v)))


def summary_entry(dataset: str, method: str, rows: list[dict]) -> dict:
    """One pair's seeds: mean, population std and n of every table column, over ok runs.

    A failed (or not available) seed is left out of the means and shows in ``ok`` < ``runs``;
    a metric's ``n`` can be below ``ok`` where an ok run lacks it (no RPE on a short track).
    """
    ok = [r for r in rows if r.get("status") == "ok"]
    metrics = {}
    for key, _, _ in COLUMNS[1:]:
        vals = [float(r[key]) for r in ok if _finite(r.get(key))]
        if vals:
            metrics[key] = {"mean": float(np.mean(vals)), "std": float(np.std(vals)),
                            "n": len(vals)}
    return {"dataset": dataset, "method": method, "type": rows[0].get("type"),
            "seeds": [r["seed"] for r in rows], "ok": len(ok), "runs": len(rows),
            "metrics": metrics}


def summarize(rows: list[dict]) -> list[dict]:
    """:func:`summary_entry` of each (dataset, method), in the rows' order (seeded rows only)."""
    groups: dict = {}
    for r in rows:
        if r.get("seed") is not None:
            groups.setdefault((r["dataset"], r["method"]), []).append(r)
    return [summary_entry(ds, m, rs) for (ds, m), rs in groups.items()]


def _summary_cell(entry: dict, key: str, fmt: str) -> str:
    m = entry["metrics"].get(key)
    if m is None:
        return "–"
    fmt = "{:.1f}" if fmt == "{}" else fmt  # a mean of counts (frames lost) is not an integer
    cell = f"{fmt.format(m['mean'])} ± {fmt.format(m['std'])}"
    return cell if m["n"] == entry["ok"] else f"{cell} (n={m['n']})"


def summary_table(entries: list[dict], rpe_delta: int = 30) -> str:
    """One line per (dataset, method): mean ± std of each column, and how many seeds were ok."""
    lines = _header(COLUMNS, rpe_delta, "seeds")
    for e in entries:
        cells = [e["method"]] + [_summary_cell(e, k, f) for k, _, f in COLUMNS[1:]]
        lines.append("| " + " | ".join(cells) + f" | {e['ok']}/{e['runs']} ok |")
    return "\n".join(lines)


def results_markdown(result: dict) -> str:
    meta = result["meta"]
    out = ["# neslam benchmark", "",
           f"Started {meta['started']} UTC, {meta['wall_s']:.0f} s wall, {meta['cpu_count']} CPUs. "
           f"Time ratio = seconds per frame / that of `{meta['reference']}` on the same dataset "
           f"in this run. s/frame is wall time including image loading; ± is the std of the "
           f"per-frame tracking time. ATE is SE(3)-aligned (Sim(3) for COLMAP, monocular), "
           f"RPE over {meta['rpe_delta']} frames. Acc/Comp: TSDF or neural mesh vs the GT mesh, "
           f"completion counted on GT surface seen by the cameras.", ""]
    if meta.get("workers"):
        out[-2] += (f" Runs were Dask tasks on {meta['workers']} workers sharing machines: "
                    f"times are contended (time ratios too); compare them with care.")
    seeds = row_seeds(result["rows"])
    summary = summarize(result["rows"]) if len(seeds) > 1 else []
    if summary:
        out[-2] += (f" Each pair ran with seeds {seeds}: the first table of a dataset is the "
                    f"mean ± std (population) over the seeds whose run was ok, failed ones "
                    f"counted in the last column, (n=k) where fewer ok runs have that metric; "
                    f"time ratios are per seed.")
    by_ds: dict = {}
    for r in result["rows"]:
        by_ds.setdefault(r["dataset"], []).append(r)
    for ds, rows in by_ds.items():
        out += [f"## {ds}", ""]
        entries = [e for e in summary if e["dataset"] == ds]
        if entries:
            out += ["Mean ± std over seeds:", "", summary_table(entries, meta["rpe_delta"]), "",
                    "Per run:", ""]
        out += [markdown_table(rows, meta["rpe_delta"]), ""]
        notes = [f"- {_run_name(r, len(seeds) > 1)}: {n}" for r in rows for n in r.get("notes", [])]
        if notes:
            out += ["Notes:", *notes, ""]
    out += ["Plots: `plots/<dataset>_trajectories.png`, `plots/<dataset>_ate.png`, "
            "`plots/ate_bars.png`.", ""]
    return "\n".join(out)


def _run_name(row: dict, several: bool) -> str:
    """The method, with its seed where the report has several (the notes' prefix)."""
    return f"{row['method']} [seed {row['seed']}]" if several and "seed" in row else row["method"]


def _save_fig(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def _top_axes(xyz: np.ndarray) -> tuple[int, int]:
    """The two world axes of largest GT spread: a 'top view' whatever the up axis is."""
    order = np.argsort(-np.ptp(xyz, axis=0))
    return tuple(sorted(order[:2].tolist()))


def write_plots(result: dict, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plot_dir = out_dir / "plots"
    plot_dir.mkdir(parents=True, exist_ok=True)
    written = []
    by_ds: dict = {}
    for key, s in result["series"].items():
        ds, method = key.split("/", 1)
        by_ds.setdefault(ds, {})[method] = s
    for ds, methods in by_ds.items():
        fig, ax = plt.subplots(figsize=(6, 5))
        gt_drawn = False
        for method, s in methods.items():
            gt, est = np.asarray(s["gt_xyz"]), np.asarray(s["est_xyz"])
            a, b = _top_axes(gt)
            if not gt_drawn:
                ax.plot(gt[:, a], gt[:, b], "k-", lw=2, label="ground truth")
                gt_drawn = True
            ax.plot(est[:, a], est[:, b], "-", lw=1, label=method)
        ax.set_xlabel("xyz"[a] + " [m]")
        ax.set_ylabel("xyz"[b] + " [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{ds}: trajectories (aligned), top view")
        ax.legend(fontsize=7)
        p = plot_dir / f"{ds}_trajectories.png"
        _save_fig(fig, p)
        plt.close(fig)
        written.append(p)

        fig, ax = plt.subplots(figsize=(7, 3.5))
        for method, s in methods.items():
            ax.plot(s["t"], s["ate_err_cm"], lw=1, label=method)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("position error [cm]")
        ax.set_title(f"{ds}: ATE over time")
        ax.legend(fontsize=7)
        p = plot_dir / f"{ds}_ate.png"
        _save_fig(fig, p)
        plt.close(fig)
        written.append(p)

    rows = [r for r in result["rows"] if r.get("ate_rmse_cm") is not None]
    if rows:
        datasets = list(dict.fromkeys(r["dataset"] for r in rows))
        methods = list(dict.fromkeys(r["method"] for r in rows))
        fig, ax = plt.subplots(figsize=(max(5, 1.2 * len(datasets) * len(methods) / 2), 4))
        w = 0.8 / len(methods)
        for j, m in enumerate(methods):
            vals = [_mean_or_nan([r["ate_rmse_cm"] for r in rows if r["dataset"] == d
                                  and r["method"] == m]) for d in datasets]
            ax.bar(np.arange(len(datasets)) + j * w, vals, w, label=m)
        ax.set_xticks(np.arange(len(datasets)) + 0.4 - w / 2)
        ax.set_xticklabels(datasets, fontsize=8)
        ax.set_ylabel("ATE RMSE [cm]")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
        several = len(row_seeds(rows)) > 1
        ax.set_title("ATE RMSE per method" + (", mean over seeds" if several else ""))
        p = plot_dir / "ate_bars.png"
        _save_fig(fig, p)
        plt.close(fig)
        written.append(p)
    return written


def _mean_or_nan(vals: list) -> float:
    return float(np.mean(vals)) if vals else np.nan


def write_report(result: dict, out_dir: str | Path) -> dict:
    """Write results.json, results.md and plots/ into ``out_dir``; returns their paths.

    With several seeds results.json also gets ``summary``: :func:`summarize` of the rows.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plots = write_plots(result, out_dir)
    if len(row_seeds(result["rows"])) > 1:
        result = {**result, "summary": summarize(result["rows"])}
    write_json_atomic(out_dir / "results.json", _clean(result))
    md = out_dir / "results.md"
    atomic_write_text(md, results_markdown(result))
    return {"json": out_dir / "results.json", "md": md, "plots": plots}


def _clean(x):
    """JSON has no NaN: non-finite floats become null."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def merge_results(results: list[dict]) -> dict:
    """Merge several runs' results: rows keyed by (dataset, method, seed), later runs win.

    Each row keeps the time ratio of its own run (every run has its own reference row), so
    ratios stay same-invocation comparisons. A row without a seed (written before rows had
    one, or a skipped dataset's) has its run's ``meta.seed``.
    """
    rows: dict = {}
    series: dict = {}
    for res in results:
        for r in res["rows"]:
            seed = r.get("seed", res.get("meta", {}).get("seed"))
            rows[(r["dataset"], r["method"], seed)] = r
        series.update(res.get("series", {}))
    order = list(dict.fromkeys(r["dataset"] for res in results for r in res["rows"]))
    merged = sorted(rows.values(), key=lambda r: order.index(r["dataset"]))
    meta = dict(results[0]["meta"])
    meta["wall_s"] = sum(r["meta"].get("wall_s", 0.0) for r in results)
    meta["merged_runs"] = [r["meta"].get("started") for r in results]
    return {"rows": merged, "series": series, "meta": meta}
