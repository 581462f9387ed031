"""``campaign``: random routes from seeded distributions, under a realism preset, on workers or Ray."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from .app import app, bad_input, console, out
from .inputs import BATCH_HELP, BATCH_INVARIANT_HELP, check_outputs, one_of, with_settings, write_or_report


@app.command("campaign")
def campaign_cmd(
    routes: int = typer.Option(20, min=1, max=100_000, help="routes to draw and run"),
    split: str = typer.Option("dev", help="route stream: dev (to tune on) or test (to report on); never the same routes"),
    skip: int = typer.Option(0, min=0, help="start this far into the stream (routes not yet run)"),
    preset: str = typer.Option("realistic", help="realism of every route (comma-separated for several, run "
                               "one after the other on the same routes): realistic, ideal"),
    length: float = typer.Option(300.0, min=100.0, max=5000.0, help="metres per route"),
    tree: str = typer.Option("infer", help="the tree every route runs"),
    policy: str = typer.Option("default", help="the policy (a shipped name or a model folder)"),
    detector: Optional[str] = typer.Option(None, help="the detector (default: the model folder's own)"),
    settings: Optional[list[str]] = typer.Option(None, "--set", help="a tree parameter for every route, KEY=VALUE "
                                                 "(repeatable; `infer-bt params` lists them)"),
    workers: int = typer.Option(1, min=1, help="local worker processes; the report is the same for any number"),
    ray: Optional[str] = typer.Option(None, help="run on Ray: auto, local, or a cluster address (the ray extra)"),
    threads: int = typer.Option(1, min=1, help="torch and BLAS threads per run (the benchmarks' setting is 1)"),
    batch: int = typer.Option(1, min=1, max=256, help=BATCH_HELP),
    batch_invariant: bool = typer.Option(False, "--batch-invariant", help=BATCH_INVARIANT_HELP),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write the report and every route's row (JSON)"),
    plot: Optional[Path] = typer.Option(None, "--plot", help="write the figure (PNG): outcomes, recoveries, time to "
                                        "recover, false detections per km"),
    force: bool = typer.Option(False, "--force", help="replace existing output files"),
) -> None:
    """Draw routes (worlds, styles, failure types, positions, sides and timings, from documented seeded
    distributions: docs/realism.md) and run each through the tree: completions, collisions, help requests with their
    reasons, recoverable failures recovered, unrecoverable ones ending in help, false detections per nominal km and
    time to recover. The same stream and seed give the same report."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from ..bt.tree_source import find_tree, read_tree
    from ..evaluation.campaign import campaign, draw_route, targets
    from ..evaluation.scenarios import SPLIT_FIRST_SEED
    from ..mission.runner import check_policy, load_policy
    from ..ood.policy import sharing
    from ..sim.realism import PRESETS
    from ..specfile import SpecError
    from ..threads import hold_threads
    from ..viz.campaign_plot import plot_campaigns

    one_of("--split", split, tuple(SPLIT_FIRST_SEED))
    presets = [p.strip() for p in preset.split(",") if p.strip()]
    if not presets:
        bad_input("--preset: give at least one preset")
    for p in presets:
        one_of("--preset", p, tuple(PRESETS))
    paths = check_outputs([], force, json=json_out, plot=plot)
    probe = draw_route(split, skip, length, presets[0], tree, policy, detector)
    recovery = with_settings(probe, settings).recovery.model_dump(exclude_unset=True) if settings else {}
    try:
        probe = draw_route(split, skip, length, presets[0], tree, policy, detector, recovery)
        check_policy(probe, read_tree(find_tree(tree)))
    except SpecError as e:
        bad_input(str(e))
    hold_threads(threads)
    policies = {(policy, detector): load_policy(policy, probe, detector)} if workers == 1 and ray is None else {}
    results = []
    for p in presets:
        with Progress(TextColumn(f"campaign · {p}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                      TimeRemainingColumn(), console=console, transient=True) as bar:
            task = bar.add_task("routes", total=routes, last="")
            with sharing(policies):
                try:
                    results.append(campaign(routes, split, length, p, tree, policy, detector, skip, workers, ray,
                                            threads, on_route=lambda r, task=task, bar=bar: bar.update(
                                                task, advance=1, last=r["outcome"]), recovery=recovery,
                                            batch=batch, batch_invariant=batch_invariant))
                except ValueError as e:  # --ray without Ray, or no cluster at the address
                    bad_input(str(e))
    t = Table(title=f"campaign · {routes} {split} routes of {length:g} m · tree {tree}"
              + "".join(f" · {k}={v}" for k, v in recovery.items()))
    for c in ("preset", "completed", "collisions", "help", "recovered", "unrecoverable → help", "false det./km",
              "recover (s, median)"):
        t.add_column(c)
    for r in results:
        rep = r["report"]
        t.add_row(r["preset"], f"{rep['completed']}/{rep['routes']}", str(rep["collisions"]), str(rep["help_requests"]),
                  f"{rep['recovered']}/{rep['recoverable']}", f"{rep['unrecoverable_with_help']}/{rep['unrecoverable']}",
                  "-" if rep["false_detections_per_km"] is None else f"{rep['false_detections_per_km']:.2f}",
                  "-" if rep["time_to_recover_s"]["median"] is None else f"{rep['time_to_recover_s']['median']:.1f}")
    out.print(t)
    for r in results:
        rep = r["report"]
        if rep["collisions_by_kind"]:
            out.print(f"{r['preset']}: collisions with {rep['collisions_by_kind']}")
        if rep["help_by_reason"]:
            out.print(f"{r['preset']}: help requests: {rep['help_by_reason']}")
        met = targets(rep)
        out.print(f"{r['preset']}: targets " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in met.items()))
    if paths["json"]:
        write_or_report(paths["json"], json.dumps({"campaigns": results}, indent=1))
    if paths["plot"]:
        plot_campaigns(results, paths["plot"])
