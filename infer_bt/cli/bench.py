"""``infer-bt bench``: throughput and latency, the thread settings and code paths the CLI runs with."""

from __future__ import annotations

import json

import typer
from rich.table import Table

from .app import bench_app, console, out
from .inputs import load_policy_arg, one_of


@bench_app.command("sim")
def bench_sim(
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
    frames: int = typer.Option(400, help="frames per resolution"),
) -> None:
    """Three-camera render rate at 64x48 and 96x72 on one thread, and collection throughput."""
    from ..bench import bench_sim as run_bench

    print_figures("bench sim", run_bench(frames), json_flag)


@bench_app.command("policy")
def bench_policy(
    model: str = typer.Option("default", help="`default` or a model folder"),
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
    reps: int = typer.Option(200, help="timed repetitions"),
) -> None:
    """Per-step latency on one thread: plain forward vs the full step (forward + KL + score + heatmap + band + bins;
    step_ms with the calibrated score, step_<score>_ms with each other one) vs pytorch-grad-cam."""
    from ..bench import bench_policy as run_bench

    load_policy_arg(model)
    print_figures("bench policy", run_bench(model, reps), json_flag)


@bench_app.command("tree")
def bench_tree(
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
    ticks: int = typer.Option(3000, help="timed ticks for the overhead figure"),
) -> None:
    """Tree tick overhead (perception excluded) and campus_300m's real-time factor with the informed tree."""
    from ..bench import bench_tree as run_bench

    print_figures("bench tree", run_bench(ticks), json_flag)


@bench_app.command("run")
def bench_run(
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
    mission: str = typer.Option("campus_300m", help="the mission to time (a built-in name or a path)"),
) -> None:
    """Real-time factor of a whole run without observers, with a Rerun recording, and with the live view; and the
    `infer-bt run` process's run time with one other core kept busy against a quiet one (busy_over_quiet)."""
    from ..bench import bench_run as run_bench

    print_figures("bench run", run_bench(str(mission)), json_flag)


@bench_app.command("soak")
def bench_soak(
    runs: int = typer.Option(10, min=1, help="campaign routes run one after the other in one process"),
    first: int = typer.Option(0, min=0, max=10_000_000, help="the first route of the campaign's dev stream"),
    preset: str = typer.Option("realistic", help="realism of every route: realistic, ideal"),
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Run campaign routes (drawn worlds and failures, as `infer-bt campaign`) one after the other in one process,
    recording to Rerun: crashes, outcomes, and resident memory at the start and end of every run (a leak shows as
    growth from the first run's end to the last's)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..bench import bench_soak as run_bench

    one_of("--preset", preset, ("ideal", "realistic"))
    with Progress(TextColumn("soak"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task("soak", total=runs, last="")
        figures = run_bench(runs, first, preset, on_run=lambda r: bar.update(
            task, advance=1, last=f"{r['outcome']} · RSS {r['rss_end_mb']:.0f} MB"))
    if json_flag:
        print(json.dumps(figures))
        return
    t = Table(title=f"bench soak · {runs} {preset} campaign routes from dev route {first}")
    for c in ("run", "seed", "outcome", "distance (m)", "RSS start (MB)", "RSS end (MB)"):
        t.add_column(c)
    for r in figures["per_run"]:
        t.add_row(str(r["run"]), str(r["seed"]), r["outcome"], str(r.get("distance_m", "-")), f"{r['rss_start_mb']:.1f}",
                  f"{r['rss_end_mb']:.1f}")
    out.print(t)
    out.print(f"crashes {figures['crashes']}; outcomes {figures['outcomes']}; RSS growth to the last run's end from the "
              f"first's {figures['rss_growth_from_first_run_end']:+.1%}, from the second's "
              f"{figures['rss_growth_from_second_run_end']:+.1%}")


@bench_app.command("campaign")
def bench_campaign(
    routes: int = typer.Option(32, min=2, max=10_000, help="dev campaign routes, the same ones in every mode (more "
                               "than --batch: a batch that is not refilled runs its last ticks short)"),
    length: float = typer.Option(100.0, min=100.0, max=5000.0, help="metres per route"),
    batch: int = typer.Option(16, min=2, max=256, help="runs in lockstep in the batched mode"),
    preset: str = typer.Option("realistic", help="realism of every route: realistic, ideal"),
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Campaign throughput in route-metres per core-second: serial, --workers 2 and --batch N on the same routes,
    in one run (a worker's wall time counts once per core); and whether each mode's routes ended as the serial
    ones did."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..bench import bench_campaign as run_bench

    one_of("--preset", preset, ("ideal", "realistic"))
    with Progress(TextColumn("bench campaign"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=True) as bar:
        task = bar.add_task("modes", total=3)
        figures = run_bench(routes, length, batch, preset, on_mode=lambda name: bar.advance(task))
    print_figures(f"bench campaign · {routes} {preset} dev routes of {length:g} m", figures, json_flag)


def print_figures(title: str, figures: dict, json_flag: bool) -> None:
    if json_flag:
        print(json.dumps(figures))
        return
    t = Table(title=title)
    t.add_column("figure")
    t.add_column("value", justify="right")
    for k, v in figures.items():
        t.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    out.print(t)
