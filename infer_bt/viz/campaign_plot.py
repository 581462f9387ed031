"""The campaign figure: how the routes ended, the failures recovered by type, the time to recover, and where along
the routes the false detections and the stops fell. One or more campaigns (``ideal`` beside ``realistic``) side by
side."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..output_files import write_atomic

OUTCOME_COLOURS = {"completed": "tab:green", "help_requested": "tab:orange", "collision": "tab:red",
                   "timeout": "tab:purple", "error": "0.3", "aborted": "0.6"}


def plot_campaigns(results: list[dict], path: str | Path) -> None:
    """Write a PNG of one or more `evaluation.campaign.campaign` results (each labelled by its preset and split)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
    labels = [f"{r['preset']} · {r['split']}" for r in results]
    width = 0.8 / max(len(results), 1)
    outcomes = [o for o in OUTCOME_COLOURS if any(o in r["report"]["outcomes"] for r in results)]
    for k, r in enumerate(results):
        rep = r["report"]
        x = np.arange(len(outcomes)) + k * width
        axes[0].bar(x, [rep["outcomes"].get(o, 0) for o in outcomes], width, label=labels[k],
                    color=[OUTCOME_COLOURS[o] for o in outcomes], alpha=1.0 - 0.45 * k, edgecolor="k")
    axes[0].set_xticks(np.arange(len(outcomes)) + width * (len(results) - 1) / 2, outcomes, rotation=20, fontsize=8)
    axes[0].set(title="how the routes ended", ylabel="routes")
    types = sorted({t for r in results for t in r["report"]["by_failure"]})
    for k, r in enumerate(results):
        by = r["report"]["by_failure"]
        share = [by[t]["ok"] / by[t]["n"] if t in by and by[t]["n"] else 0.0 for t in types]
        bars = axes[1].bar(np.arange(len(types)) + k * width, share, width, label=labels[k], alpha=1.0 - 0.45 * k)
        for b, t in zip(bars, types):
            if t in by:
                axes[1].text(b.get_x() + b.get_width() / 2, b.get_height() + 0.02, f"{by[t]['ok']}/{by[t]['n']}",
                             ha="center", fontsize=7)
    axes[1].axhline(0.9, color="0.5", ls="--", lw=1)
    axes[1].set_xticks(np.arange(len(types)) + width * (len(results) - 1) / 2, types, rotation=20, fontsize=8)
    axes[1].set(title="recovered (recoverable) or help (not)", ylim=(0, 1.12))
    axes[1].legend(fontsize=7, loc="lower right")
    for k, r in enumerate(results):
        times = [f["time_to_recover_s"] for row in r["runs"] for f in row["judged"]["failures"]
                 if f.get("time_to_recover_s") is not None]
        if times:
            axes[2].hist(times, bins=20, alpha=0.6, label=labels[k])
    axes[2].set(title="time from detection to recovery", xlabel="s", ylabel="failures")
    if axes[2].get_legend_handles_labels()[0]:
        axes[2].legend(fontsize=7)
    for k, r in enumerate(results):
        per_km = [row["judged"]["false_detections"] / row["judged"]["nominal_km"] for row in r["runs"]
                  if row["judged"]["nominal_km"] > 0]
        if per_km:
            axes[3].hist(per_km, bins=15, alpha=0.6, label=f"{labels[k]}: {r['report']['false_detections_per_km']}/km")
    axes[3].axvline(1.0, color="0.5", ls="--", lw=1)
    axes[3].set(title="false detections per nominal km", xlabel="per km, per route", ylabel="routes")
    if axes[3].get_legend_handles_labels()[0]:
        axes[3].legend(fontsize=7)
    n = results[0]["routes"] if results else 0
    fig.suptitle(f"campaign: {n} routes of {results[0]['length_m']:g} m each" if results else "campaign")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    write_atomic(path, buf.getvalue())
