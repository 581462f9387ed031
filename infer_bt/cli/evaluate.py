"""Evaluation: scenario success rates (``eval``), the OOD report, the paper's detection protocol, closed-loop drives
and the guard's free-space report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from ..output_files import check_output, check_output_folder, write_atomic
from ..tree_parameters import PARAMETERS
from .app import app, bad_input, console, out, say
from .inputs import (
    BATCH_HELP,
    BATCH_INVARIANT_HELP,
    FORCE_HELP,
    check_outputs,
    dataset,
    load_policy_arg,
    mission_arg,
    mission_inputs,
    one_of,
    runs_by_default,
    with_detector,
    with_settings,
    write_or_report,
)


@app.command("eval")
def eval_cmd(
    missions: Optional[list[str]] = typer.Argument(None, help="scenario missions: paths or built-in names (default: "
                                                   "the built-in scenario missions the policy can run: nf1_… nf3_… "
                                                   "for a path follower; for a goal-conditioned policy nf1, nf3 and "
                                                   "nf4_infeasible_goal, the paper's GNM protocol)"),
    trees: str = typer.Option("infer,infer_blind,il_only", help="comma-separated trees to compare"),
    policy: Optional[str] = typer.Option(None, help="run every mission with this policy (a shipped model: default, "
                                         "gnm; or a model folder) instead of the mission's own"),
    seeds: int = typer.Option(10, min=1, help="seeds per mission and tree (the first N of the split's stream)"),
    split: str = typer.Option("dev", help="seed stream: dev (seeds 0.., to tune on) or test (seeds 100000.., to report)"),
    skip: int = typer.Option(0, min=0, help="start this far into the split's stream: seeds not yet run (e.g. --split "
                             "test --skip 60 --seeds 60 runs 100060..100119)"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write every run's summary and the table (JSON)"),
    without_failures: bool = typer.Option(False, "--without-failures", help="drop the missions' failures (nominal runs)"),
    workers: int = typer.Option(1, min=1, help="local worker processes (each loads the model once); the results are "
                                "the same for any number"),
    ray: Optional[str] = typer.Option(None, help="run on Ray instead: auto (a running cluster, else a local instance), "
                                      "local, or a cluster address (needs the ray extra: pip install 'infer-bt\\[ray]')"),
    threads: int = typer.Option(1, min=1, help="torch and BLAS threads per run (the benchmarks' setting is 1)"),
    batch: int = typer.Option(1, min=1, max=256, help=BATCH_HELP),
    batch_invariant: bool = typer.Option(False, "--batch-invariant", help=BATCH_INVARIANT_HELP),
    detector: Optional[str] = typer.Option(None, help="comma-separated detectors to compare, each driving the same "
                                           "trees (those the missions' model calibrated; `infer-bt detectors` lists "
                                           "the kinds), each with the tree parameters its model tuned for it "
                                           "(`infer-bt tune-detection`); default: each mission's own"),
    settings: Optional[list[str]] = typer.Option(None, "--set", help="a tree parameter for every run, KEY=VALUE "
                                                 "(repeatable; a mission's recovery: key, as `infer-bt params` lists "
                                                 "them, or n_consecutive): e.g. --set memory_radius_m=0 switches the "
                                                 "memory off"),
    preset: Optional[str] = typer.Option(None, help="run every mission under this realism preset (ideal, realistic) in "
                                         "place of its own realism: section"),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """Det. SR, Han. SR and time from first detection to recovery / get_help, per failure type and tree (the
    paper's Table II protocol), over seeds of the scenario missions with the mission's policy; and how many runs had a
    false detection (n ticks above the band before any failure took effect). A mission without failures
    (--without-failures) is handled when it completes."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from ..evaluation.scenarios import SPLIT_FIRST_SEED, evaluate, table_rows
    from ..mission.runner import check_policy, load_policy, mission_tree
    from ..shipped import scenario_missions
    from ..threads import hold_threads

    one_of("--split", split, tuple(SPLIT_FIRST_SEED))
    specs = [mission_arg(str(p)) for p in (missions or scenario_missions())]
    if policy is not None:
        specs = [m.model_copy(update={"policy": policy}) for m in specs]
    if not missions:  # the built-in set for the policy run (--policy, else the shipped default)
        specs = [m for m in specs if runs_by_default(m, policy or "default")]
    if not specs:
        bad_input("no missions given, and no built-in scenario missions are installed")
    json_out = check_outputs([f for m in specs for f in mission_inputs(m)], force, json=json_out)["json"]
    if without_failures:
        specs = [m.model_copy(update={"failures": []}) for m in specs]
    if preset is not None:
        from ..sim.realism import PRESETS, RealismSpec

        one_of("--preset", preset, tuple(PRESETS))
        specs = [m.model_copy(update={"realism": RealismSpec.model_validate({"preset": preset})}) for m in specs]
    if detector is not None:
        dets = [d.strip() for d in detector.split(",") if d.strip()]
        if not dets:
            bad_input("--detector: give at least one detector")
        specs = [with_detector(m, d) for m in specs for d in dets]
    else:
        specs = [with_detector(m) for m in specs]
    if settings:  # after the detectors' own tuned values (with_detector): --set wins
        specs = [with_settings(m, settings) for m in specs]
    names = [t.strip() for t in trees.split(",") if t.strip()]
    if not names:
        bad_input("--trees: give at least one tree")
    for m in specs:  # every (mission, tree) pair is checked before the first run starts
        for t in names:
            src, dropped = mission_tree(m, t)
            check_policy(m, src)
            if dropped:
                say(f"{m._source[0] or m.name}: tree {t!r} does not declare {', '.join(dropped)}; those values are not "
                    "used in its runs", "yellow", "note: ")
    hold_threads(threads)
    policies = ({(m.policy, m.detector): load_policy(m.policy, m) for m in specs} if workers == 1 and ray is None
                else {})
    with Progress(TextColumn("eval"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console, transient=True) as bar:
        task = bar.add_task("runs", total=len(specs) * len(names) * seeds)
        try:
            result = evaluate(specs, names, seeds, policies, on_run=lambda d: bar.advance(task), split=split,
                              workers=workers, ray=ray, threads=threads, skip=skip, batch=batch,
                              batch_invariant=batch_invariant)
        except ValueError as e:  # --ray without Ray, or no cluster at the address
            bad_input(str(e))
    t = Table(title=f"scenario missions · {seeds} {split} seeds (from {result['first_seed']})"
              + (f" · policy {policy}" if policy else "") + (f" · {preset}" if preset else ""))
    for c in ("failure", "detector", "tree", "Det. SR", "Han. SR", "time (s)", "false det.", "step (ms)", "outcomes"):
        t.add_column(c)
    for row in table_rows(result):
        t.add_row(*row)
    out.print(t)
    for r in result["runs"]:
        if r["outcome"] == "error":
            say(f"{r['mission']} · {r['tree']} · seed {r['seed']}: {r['reason']}", "red", "run failed: ")
    if json_out:
        result = {**result, "settings": list(settings or [])}
        write_or_report(json_out, json.dumps({**result, "preset": preset} if preset else result, indent=1))


@app.command("tune-detection")
def tune_detection(
    sweeps: list[str] = typer.Argument(..., help="VALUE=FILE[,FILE] per value of n_consecutive: the JSON of `infer-bt "
                                       "eval --set n_consecutive=VALUE --json FILE` on dev seeds (with failures, and "
                                       "--without-failures for nominal runs), the same runs for every value"),
    tree: str = typer.Option("infer", help="the tree whose runs are read"),
    prefer: int = typer.Option(4, min=1, help="the value a tie goes to (the missions' own)"),
    write: Optional[Path] = typer.Option(None, help="record the chosen values in this model folder's band.json, where "
                                         "`eval --detector` and `run --detector` take them"),
) -> None:
    """Each detector's own n_consecutive, from a dev-seed sweep of eval runs, by one rule: the most handled runs (a
    nominal run is handled when it completes) less the runs with a false detection; a tie goes to --prefer, then to
    the larger value. Test-split files are refused: tune on dev, report on test."""
    from ..evaluation.detection_tuning import TuningError, choose, provenance, write_tree_parameters

    sweep: dict[int, list[tuple[str, dict]]] = {}
    for item in sweeps:
        value, sep, names = item.partition("=")
        if not sep or not value.strip().isdigit() or int(value) < 1 or not names.strip(","):
            bad_input(f"{item}: give VALUE=FILE[,FILE], VALUE a whole number of ticks (e.g. 4=n4.json,n4n.json)")
        for name in (n for n in names.split(",") if n):
            path = Path(name)
            try:
                sweep.setdefault(int(value), []).append((str(path), json.loads(path.read_text())))
            except (OSError, UnicodeDecodeError) as e:
                bad_input(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}")
            except json.JSONDecodeError as e:
                bad_input(f"{path}: line {e.lineno}: not JSON ({e.msg})")
    try:
        choices = choose(sweep, tree, prefer)
    except TuningError as e:
        bad_input(str(e))
    except (KeyError, TypeError) as e:
        bad_input(f"not an eval JSON (no {e} in its runs): write it with `infer-bt eval --json`")
    t = Table(title=f"n_consecutive per detector · tree {tree} · handled / false det. / runs, score")
    t.add_column("detector")
    for v in sorted(sweep):
        t.add_column(f"n = {v}", justify="right")
    t.add_column("chosen", justify="right")
    for c in choices:
        t.add_row(c.detector, *(f"{h} / {f} / {n}, {c.score(v)}" for v, (h, f, n) in sorted(c.by_value.items())),
                  str(c.chosen))
    out.print(t)
    if write is not None:
        if not (write / "band.json").is_file():
            bad_input(f"--write: {write} is not a calibrated model folder (no band.json)")
        check_output_folder(write, "--write")
        out.print(f"wrote {write_tree_parameters(write, choices, provenance(sweep, tree, prefer))}")


@app.command("guard-report")
def guard_report_cmd(
    model: str = typer.Option("default", help="`default` (shipped) or a model folder (with ranges.pt or proximity.pt)"),
    episodes: int = typer.Option(30, min=1, help="held-out worlds to render frames in (about 73 frames each)"),
    seed: int = typer.Option(7, min=0, max=2**32 - 1, help="the frames' seed (the shipped free-space net was trained on seed 0)"),
    clearance: float = typer.Option(PARAMETERS["guard_clearance_m"].default, min=0.1,
                                    max=PARAMETERS["guard_clearance_m"].le,
                                    help="the guard's clearance (m) to score it at (guard_clearance_m)"),
    json_flag: bool = typer.Option(False, "--json", help="print the report as one JSON object"),
) -> None:
    """How well the folder's camera-based free-space estimate serves the tree's guard, frame by frame, against the
    renderer's depth: how often it would stop a straight drive with the way clear (false blocks), and how often it
    would miss something nearer than the clearance in the way (misses, in that one frame)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from ..evaluation.guard_report import guard_report

    policy = load_policy_arg(model, None)
    with Progress(TextColumn("guard-report: render"), BarColumn(), MofNCompleteColumn(), console=console,
                  transient=True) as bar:
        task = bar.add_task("render", total=episodes)
        report = guard_report(policy.folder, policy.model.cfg.rig().column_angles(), episodes, seed, clearance,
                              on_progress=lambda i, n: bar.update(task, completed=i))
    if json_flag:
        print(json.dumps(report))
        return
    t = Table(title=f"guard report · {model} · clearance {clearance:g} m · {report['frames']} frames (seed {seed})")
    for c in ("net", f"false blocks (of {report['clear_frames']})", f"misses (of {report['near_frames']})"):
        t.add_column(c)
    for name, r in report["nets"].items():
        fb, miss = r["false_block_rate"], r["miss_rate"]
        t.add_row(name, "-" if fb is None else f"{fb:.3f}", "-" if miss is None else f"{miss:.3f}")
    out.print(t)


@app.command("ood-report")
def ood_report(
    model: str = typer.Option("default", help="`default` (shipped) or a folder with policy.pt and band.json"),
    out_dir: Path = typer.Option(..., "--out", help="folder for report.json, roc.png, heatmaps.png"),
    seeds: int = typer.Option(6, min=1, help="held-out worlds per segment kind and style group"),
    json_flag: bool = typer.Option(False, "--json", help="print the report as one JSON object"),
    detector: Optional[str] = typer.Option(None, help="the calibrated detector to report (`infer-bt detectors` lists "
                                           "the kinds); default: the model's"),
    split: str = typer.Option("dev", help="world seeds: dev (from 0, to tune on) or test (from 100000, to report)"),
    data: Optional[Path] = typer.Option(None, "--data", help="report on these episodes instead (your own, e.g. from "
                                        "import-bag): the paper's detection and recognition figures, with --labels"),
    labels: Optional[Path] = typer.Option(None, "--labels", help="with --data: CSV of failure intervals by time, "
                                          "start_s,end_s[,bins][,episode] (docs/own-data.md)"),
) -> None:
    """Per-frame AUROC per failure type (familiar and novel styles) of a detector's score, beside every other
    calibrated detector's; band false alarms; side-bin accuracy. With --data and --labels: the paper's detection
    and recognition figures of every calibrated detector on your recorded episodes."""
    from rich.progress import Progress, TextColumn, TimeElapsedColumn

    from ..evaluation.ood_report import build_report, write_plots
    from ..evaluation.scenarios import SPLIT_FIRST_SEED

    one_of("--split", split, tuple(SPLIT_FIRST_SEED))
    check_output_folder(out_dir, "--out")
    if (data is None) != (labels is None):
        bad_input("--data and --labels go together: episodes and the failure intervals marked in them")
    if data is not None and labels is not None:
        _recorded_report(model, detector, data, labels, out_dir, json_flag)
        return
    for name in ("report.json", "roc.png", "heatmaps.png"):
        check_output(out_dir / name, "--out")
    policy = load_policy_arg(model, detector)
    with Progress(TextColumn("ood-report: {task.completed} frames"), TimeElapsedColumn(), console=console) as bar:
        task = bar.add_task("frames", total=None)
        report, raw = build_report(policy, seeds, on_progress=lambda n: bar.update(task, completed=n),
                                   first_seed=SPLIT_FIRST_SEED[split])
        report["split"] = split
    write_atomic(out_dir / "report.json", json.dumps(report, indent=2))
    plots = write_plots(out_dir, raw, report)
    if json_flag:
        print(json.dumps(report))
        return
    t = Table(title=f"OOD report · {report['model']} · score {report['score']} · alpha {report['alpha']}")
    t.add_column("type")
    # a two-sided band flags both ways: its AUROC ranks frames by how far outside the band they are
    t.add_column("AUROC" if policy.band.sides == 1 else "AUROC (two-sided)", justify="right")
    t.add_column("familiar", justify="right")
    t.add_column("novel", justify="right")
    others = [n for n in report.get("auroc_by_score", {}) if n != report["score"]]
    if not others and "auroc_kl" in report:
        others, report = ["vib_kl"], {**report, "auroc_by_score": {"vib_kl": report["auroc_kl"]}}
    for n in others:
        t.add_column("vib_kl (paper)" if n == "vib_kl" else n, justify="right")
    for k, v in report["auroc"].items():
        g = report["auroc_by_group"]
        row = [k, f"{v:.3f}", f"{g['familiar'].get(k, float('nan')):.3f}", f"{g['novel'].get(k, float('nan')):.3f}"]
        row += [f"{report['auroc_by_score'][n][k]:.3f}" for n in others]
        t.add_row(*row)
    out.print(t)
    onset = (f" (band alone {report['false_alarm_rate_band']:.3f}, with the onset channel at alpha {report['onset']['alpha']})"
             if report.get("onset") else "")
    out.print(f"detector false-alarm rate {report['false_alarm_rate']:.3f}{onset} over {report['n']['nominal_windows']} windows; "
              f"side-bin accuracy {report['bin_accuracy']:.3f} (strict side {report['side_accuracy']:.3f}) "
              f"on {report['detected_side_frames']} detected side-pedestrian frames; heaviest bin on the pedestrian's "
              f"side on every such frame {report['bin_accuracy_all']:.3f}")
    out.print("wrote " + ", ".join(str(p) for p in [out_dir / "report.json", *plots]))


@app.command("benchmark-ood")
def benchmark_ood(
    model: str = typer.Option("default", help="`default` (shipped) or a folder with policy.pt and band.json"),
    out_dir: Path = typer.Option(..., "--out", help="folder for benchmark.json and fig3.png"),
    detector: Optional[str] = typer.Option(None, help="comma-separated calibrated detectors to compare (default: "
                                           "every one the model's band.json has)"),
    n: int = typer.Option(180, min=2, help="trajectories (even): half with one failure at 8 s, half normal; the "
                          "paper's test set has 180"),
    json_flag: bool = typer.Option(False, "--json", help="print the report as one JSON object"),
    workers: int = typer.Option(1, min=1, help="local worker processes (each loads the detectors once); the results "
                                "are the same for any number"),
    ray: Optional[str] = typer.Option(None, help="run on Ray instead: auto, local, or a cluster address (needs the "
                                      "ray extra)"),
    threads: int = typer.Option(1, min=1, help="torch and BLAS threads per worker (the benchmarks' setting is 1)"),
) -> None:
    """The paper's detection / recognition benchmark (its Fig. 3): N ten-second trajectories of held-out worlds,
    every detector on the same frames; detection ROC across the band's alpha, per-bin recognition ROCs at a TPR of
    0.9, on each detector's score and band alone (the paper's protocol) and with its alarm's onset and change
    channels too (as a run flags). Writes benchmark.json and a four-panel figure."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from ..evaluation.paper_benchmark import benchmark, write_figure
    from ..ood.model_folder import calibrated_names, policy_folder

    if n % 2:
        bad_input(f"--n: {n} is odd; the test set is half failures, half normal")
    check_outputs((), out=out_dir / "benchmark.json")  # checked before minutes of work, not after
    check_outputs((), out=out_dir / "fig3.png")
    first = load_policy_arg(model)
    folder = policy_folder(model)
    names = ([d.strip() for d in detector.split(",") if d.strip()] if detector
             else calibrated_names(json.loads((folder / "band.json").read_text())))
    if not names:
        bad_input("--detector: give at least one detector")
    policies = {}
    for name in names:
        p = first if name == first.detector_name else load_policy_arg(model, name)
        if p.alarm.band.deviations is None:
            bad_input(f"{folder}: the {name} band was saved without its calibration deviations, which tracing alpha "
                       f"needs; recalibrate (`infer-bt calibrate --model {folder} --data ...`)")
        policies[p.detector_name] = p
    with Progress(TextColumn("benchmark-ood"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console, transient=True) as bar:
        task = bar.add_task("trajectories", total=n)
        try:
            report = benchmark(policies, n, on_progress=lambda i, total: bar.update(task, completed=i), model=model,
                               workers=workers, ray=ray, threads=threads)
        except ValueError as e:  # --ray without Ray, or no cluster at the address
            bad_input(str(e))
    report["model"] = str(model)
    write_atomic(out_dir / "benchmark.json", json.dumps(report, indent=1))
    write_figure(report, out_dir / "fig3.png")
    if json_flag:
        print(json.dumps(report))
        return
    t = Table(title=f"the paper's OOD benchmark · {n} trajectories · {report['model']}")
    for c in ("detector", "detection AUC", "TPR / FPR at its alpha", "alpha at TPR 0.9", "left", "middle", "right",
              "step (ms)"):
        t.add_column(c, justify="left" if c == "detector" else "right")
    rows = [(name, d) for name, d in report["detectors"].items()]
    rows += [(f"{name}, whole alarm", d) for name, d in report["alarms"].items()]
    for name, d in rows:
        rec = [("-" if d["recognition_auc"][b] is None else f"{d['recognition_auc'][b]:.2f}")
               for b in ("left", "middle", "right")]
        t.add_row(name, f"{d['detection_auc']:.2f}", f"{d['tpr_at_shipped_alpha']:.2f} / {d['fpr_at_shipped_alpha']:.2f}",
                  f"{d['alpha_at_tpr_0.9']:g}", *rec, f"{d['step_ms']:.1f}")
    out.print(t)
    out.print(f"wrote {out_dir / 'benchmark.json'}, {out_dir / 'fig3.png'}")


@app.command("closed-loop")
def closed_loop_cmd(
    model: str = typer.Option("default", "--model", "--policy", help="a shipped model (default, gnm) or a model folder; "
                              "a goal-conditioned one follows the route's goal views"),
    seeds: int = typer.Option(10, min=1, help="held-out worlds per segment kind"),
    length_m: float = typer.Option(100.0, "--length-m", help="route length to drive"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write every run as JSON"),
) -> None:
    """The policy alone (no tree) follows the path through each segment kind: reached / collided per seed."""
    from ..evaluation.closed_loop import closed_loop

    if not 1.0 <= length_m <= 5000.0:
        bad_input(f"--length-m: {length_m:g} is not between 1 and 5000 m")
    json_out = check_outputs((), json=json_out)["json"]
    policy = load_policy_arg(model)

    def show(r: dict) -> None:
        goals = f" goals passed {r['goals_passed']}/{r['goals']}" if "goals" in r else ""
        console.print(f"{r['kind']:9s} seed {r['seed']}: {'reached' if r['reached'] else 'FAILED'} "
                      f"s={r['s_m']} m t={r['t_s']} s collision={r['collision']} |lat|={r['mean_abs_lateral_m']}{goals}")

    result = closed_loop(policy, seeds, length_m, on_run=show)
    if json_out:
        write_or_report(json_out, json.dumps(result, indent=2))
    out.print(f"reached {length_m:g} m without collision: " + ", ".join(f"{k} {v}/{seeds}" for k, v in result["reached"].items()))


def _recorded_report(model: str, detector: Optional[str], data: Path, labels: Path, out_dir: Path,
                     json_flag: bool) -> None:
    """`ood-report --data --labels`: every calibrated detector (or the one named) on recorded episodes."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from ..evaluation.recorded_report import read_labels, recorded_report
    from ..ood.model_folder import calibrated_names, policy_folder

    dataset(data)
    marks = read_labels(labels)
    report_path = check_output(out_dir / "report.json", "--out")
    first = load_policy_arg(model, detector)
    names = [first.detector_name] if detector else calibrated_names(
        json.loads((policy_folder(model) / "band.json").read_text()))
    policies = {n: first if n == first.detector_name else load_policy_arg(model, n) for n in names}
    with Progress(TextColumn("ood-report"), BarColumn(), MofNCompleteColumn(), console=console) as bar:
        task = bar.add_task("trajectories", total=None)
        try:
            report = recorded_report(policies, data, marks, on_progress=lambda i, n: bar.update(task, completed=i,
                                                                                                total=n))
        except ValueError as e:
            bad_input(str(e))
    report["model"] = model
    write_atomic(report_path, json.dumps(report, indent=2))
    if json_flag:
        print(json.dumps(report))
        return
    t = Table(title=f"detection and recognition on {data} · {report['failures']} failure and {report['normals']} "
                    f"normal trajectories of {report['T']} frames")
    for col in ("detector", "detection AUC", "TPR · FPR at its alpha", "alpha at TPR 0.9", "recognition AUC l · m · r"):
        t.add_column(col, justify="left" if col == "detector" else "right")
    for name, e in report["detectors"].items():
        rec = e["recognition_auc"]
        rec_s = " · ".join("–" if rec is None or rec.get(b) is None else f"{rec[b]:.2f}" for b in ("left", "middle", "right"))
        t.add_row(name, f"{e['detection_auc']:.3f}", f"{e['tpr_at_shipped_alpha']:.2f} · {e['fpr_at_shipped_alpha']:.2f}",
                  f"{e['alpha_at_tpr_0.9']:g}", rec_s)
    out.print(t)
    if report["unused_labels"]:
        say(f"{labels}: intervals on lines {', '.join(map(str, report['unused_labels']))} fall outside every episode",
            "yellow")
    out.print(f"wrote {report_path}")
