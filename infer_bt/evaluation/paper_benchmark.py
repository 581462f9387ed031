"""The paper's OOD detection / recognition benchmark (its Sec. IV-A and Fig. 3) on the built-in simulator.

The test set: ``n`` trajectories of 10 s (100 ticks) driven by the expert, half with one failure taking effect at
the 8 s mark — split as the paper's 90: a third sensor failures, a third blocked paths (dead ends and local minima
alike), a third close pedestrians — and half normal. Half of each are in the novel styles (office, garden), half in
familiar-looking worlds; every world is drawn from the collection's ``test`` stream at its own base seed
(`FIRST_SEED`), apart from the training and calibration streams. Every detector steps the same frames through its
own alarm (a fresh `OODAwarePolicy` per detector, reset at each trajectory), and the frames are scored with
`paper_protocol`: the band is traced across α, the alarm's other channels stay at their calibrated levels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Callable, Iterator

import numpy as np

from ..data.collect import episode_world
from ..ood.bins import bin_masses
from ..robot import Observation
from ..sim.expert import Expert
from ..sim.render import CameraRig
from ..sim.robot import SimRobot
from ..sim.spec import FailureSpec
from ..sim.style import FAMILIAR_STYLES, NOVEL_STYLES
from .paper_protocol import (
    ScoredTrajectory,
    alpha_at_tpr,
    detection_auc,
    detection_points,
    failure_objects,
    recognition,
    truth_bins,
)

FIRST_SEED = 200_000  # the benchmark's worlds: apart from the dev / test seeds of the scenario evaluation too
STEPS, ONSET = 100, 80  # 10 s at 10 Hz, the failure at 8 s
ALPHAS = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9)
# the paper's 90 failures: 30 sensor failures, 30 blocked paths, 30 close-range dynamic obstacles
MIX = ("sensor_failure", "dead_end", "dynamic_obstacle", "sensor_failure", "local_minimum", "dynamic_obstacle")


@dataclass(frozen=True)
class TrajectorySpec:
    index: int
    failure: str | None  # None: a normal trajectory
    novel: bool  # in a novel style (office, garden), else familiar-looking


def test_set(n: int = 180) -> list[TrajectorySpec]:
    """``n`` (even) trajectories: the first half with failures in the paper's mix, the second half normal; styles
    alternate between novel and familiar within each half."""
    if n < 2 or n % 2:
        raise ValueError("the test set needs an even number of trajectories, at least 2")
    half = n // 2
    out = [TrajectorySpec(i, MIX[i % len(MIX)], bool(i % 2)) for i in range(half)]
    return out + [TrajectorySpec(half + i, None, bool(i % 2)) for i in range(half)]


def drive(spec: TrajectorySpec, rig: CameraRig,
          on_start: Callable[[SimRobot], None] | None = None) -> Iterator[tuple[Observation, tuple[bool, bool, bool]]]:
    """The trajectory's ``(observation, ground-truth bins)`` per tick, the expert driving (deterministic);
    ``on_start(robot)`` is called before the first tick (to hand goal-conditioned policies the route's goal views)."""
    styles = NOVEL_STYLES if spec.novel else FAMILIAR_STYLES
    style = styles[spec.index % len(styles)]
    world, wseed = episode_world(FIRST_SEED, "test", spec.index, style, 40.0, 6.0)
    failures = [FailureSpec(type=spec.failure, t_s=ONSET / 10)] if spec.failure else []
    robot = SimRobot(world, seed=wseed, failures=failures, rig=rig)
    expert = Expert(robot.world.route)
    if on_start is not None:
        on_start(robot)
    for tick in range(STEPS):
        obs = robot.observe()
        started = spec.failure is not None and tick >= ONSET
        truth = (truth_bins(obs.pose, rig, failure_objects(robot.world, robot.crowd),
                            blackout=spec.failure == "sensor_failure") if started else (False, False, False))
        yield Observation(images=obs.images, pose=np.asarray(obs.pose, float), t=float(obs.t)), truth
        robot.command(*expert.act(robot.pose, robot.pedestrian_states()))


def score_one(policies: dict, spec: TrajectorySpec) -> tuple[dict, dict, int]:
    """One trajectory through every detector: ``{name: ScoredTrajectory}``, ``{name: seconds stepping}``, ticks."""
    rig = next(iter(policies.values())).model.cfg.rig()
    rows: dict[str, list] = {name: [] for name in policies}
    spent = {name: 0.0 for name in policies}
    truths = []
    for p in policies.values():
        p.reset()

    def goals(robot: SimRobot) -> None:  # each goal-conditioned policy its own chain along the route
        for p in policies.values():
            if getattr(p, "goal_conditioned", False):
                p.follow_goal_views(*robot.route_goal_views(p.model.cfg.goals_every_m))

    for obs, truth in drive(spec, rig, goals):
        truths.append(truth)
        for name, p in policies.items():
            t = p.t
            t0 = time.perf_counter()
            r = p.step(obs)
            spent[name] += time.perf_counter() - t0
            band = p.alarm.band
            k = min(t, band.T - 1)
            up = (r.score - band.mu[k]) / band.mod[k]
            rows[name].append((up, bool(r.onset_flag), bin_masses(r.heatmap)))
    scored = {}
    for name, p in policies.items():
        up, extra, mass = (np.array(c) for c in zip(*rows[name]))
        two = p.alarm.band.lower_width is not None  # below the mean is the same deviation, negated
        scored[name] = ScoredTrajectory(up, mass, ONSET if spec.failure else None, np.array(truths),
                                        -up if two else None, extra)
    return scored, spent, len(truths)


def score_job(job: tuple[str, tuple[str, ...], TrajectorySpec]) -> tuple[dict, dict, int]:
    """A `workers.run_jobs` job: ``(model, detectors, spec)`` scored with this process's policies."""
    from ..ood.policy import shared_policy

    model, names, spec = job
    return score_one({name: shared_policy(model, name) for name in names}, spec)


def score_trajectories(policies: dict, specs: list[TrajectorySpec],
                       on_progress: Callable[[int, int], None] | None = None, model: str = "default",
                       workers: int = 1, ray: str | None = None, threads: int = 1) -> tuple[dict, dict]:
    """Every detector's `ScoredTrajectory` per spec (``{name: [..]}``) and its mean step time (ms). The trajectories go
    to ``workers`` local processes or to Ray (`workers.run_jobs`), each loading ``model``'s detectors once; the
    result is the same for any number of workers. ``policies`` (by detector name) serve the jobs run here."""
    from ..ood.policy import sharing
    from ..workers import JobError, run_jobs

    names = tuple(policies)
    jobs = [(model, names, spec) for spec in specs]
    finished = [0]

    def done(i: int, r) -> None:
        finished[0] += 1
        if on_progress:
            on_progress(finished[0], len(jobs))

    with sharing({(model, n): p for n, p in policies.items()}):
        results = run_jobs(score_job, jobs, workers=workers, ray=ray, threads=threads, on_done=done)
    failed = [(spec.index, r) for spec, r in zip(specs, results) if isinstance(r, JobError)]
    if failed:
        raise RuntimeError(f"trajectory {failed[0][0]} could not be scored: {failed[0][1]}")
    scored = {name: [r[0][name] for r in results] for name in names}
    steps = sum(r[2] for r in results)
    return scored, {name: sum(r[1][name] for r in results) / max(steps, 1) * 1e3 for name in names}


def band_widths(policy, alphas=ALPHAS) -> dict[float, tuple[float, float | None]]:
    """The detector's band re-levelled at each α (`FunctionalBand.at`): (upper, lower) widths."""
    out = {}
    for a in alphas:
        b = policy.alarm.band.at(a)
        out[float(a)] = (b.width, b.lower_width)
    return out


def detection_entry(policy, trajs: list[ScoredTrajectory], alphas) -> dict:
    """The detection half of a detector's entry: the ROC points and AUC over ``alphas``, TPR / FPR at the band's
    own α, and the α whose TPR first reaches 0.9."""
    pts = detection_points(trajs, band_widths(policy, alphas))
    band = policy.alarm.band
    shipped = detection_points(trajs, {band.alpha: (band.width, band.lower_width)})[0]
    return {"detection_auc": detection_auc(pts), "points": pts, "alpha_at_tpr_0.9": alpha_at_tpr(pts, 0.9),
            "shipped_alpha": band.alpha, "tpr_at_shipped_alpha": shipped["tpr"], "fpr_at_shipped_alpha": shipped["fpr"]}


def protocol_entry(policy, trajs: list[ScoredTrajectory], alphas) -> dict:
    """A detector's entry: `detection_entry`, and the per-bin recognition ROCs and AUCs at the α of TPR 0.9."""
    entry = detection_entry(policy, trajs, alphas)
    a90 = entry["alpha_at_tpr_0.9"]
    rec = recognition(trajs, band_widths(policy, (a90,))[a90])
    recognises = any(np.any(t.bin_mass > 0) for t in trajs)  # False: an all-zero heatmap (flow, rnd)
    return {**entry, "recognises": recognises, "recognition_auc": {b: r["auc"] for b, r in rec.items()},
            "recognition": rec}


def benchmark(policies: dict, n: int = 180, on_progress: Callable[[int, int], None] | None = None,
              alphas=ALPHAS, model: str = "default", workers: int = 1, ray: str | None = None,
              threads: int = 1) -> dict:
    """The JSON report. ``detectors``: per detector, the paper's protocol on its score and band alone — the
    detection ROC points and AUC, TPR / FPR at its shipped α, the α at TPR 0.9 and the per-bin recognition ROCs and
    AUCs there — and its mean step time. ``alarms``: the same with the alarm's onset and change channels at their
    calibrated levels (as a run flags), for detectors that have them."""
    specs = test_set(n)
    scored, step_ms = score_trajectories(policies, specs, on_progress, model, workers, ray, threads)
    report: dict = {"n": n, "failures": {f: sum(s.failure == f for s in specs) for f in MIX}, "alphas": list(alphas),
                    "first_seed": FIRST_SEED, "default": next(iter(policies), None), "detectors": {}, "alarms": {}}
    for name, p in policies.items():
        alone = [replace(t, extra=None) for t in scored[name]]
        report["detectors"][name] = {**protocol_entry(p, alone, alphas), "step_ms": step_ms[name]}
        if p.alarm.onset is not None or p.alarm.change is not None:
            report["alarms"][name] = {**protocol_entry(p, scored[name], alphas), "step_ms": step_ms[name]}
    return report


def write_figure(report: dict, path) -> None:
    """Four panels laid out like the paper's Fig. 3: detection across α; left, middle, right recognition. Every
    detector's score and band alone is a curve; the default detector's whole alarm is a dotted one beside it; a
    detector without recognition has no curve in the recognition panels (its legend entry says so)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..output_files import write_atomic

    fig, axes = plt.subplots(1, 4, figsize=(16, 4.2))
    for name, d in report["detectors"].items():
        pts = sorted((p["fpr"], p["tpr"]) for p in d["points"])
        x, y = zip(*([(0.0, 0.0)] + pts + [(1.0, 1.0)]))
        recognises = d.get("recognises", True)
        line, = axes[0].plot(x, y, marker="o", ms=3, label=f"{name} (AUC {d['detection_auc']:.2f})"
                             + ("" if recognises else ", no recognition"))
        if name == report.get("default", name) and name in report.get("alarms", {}):  # as a run flags: all channels
            a = report["alarms"][name]
            ax_pts = sorted((p["fpr"], p["tpr"]) for p in a["points"])
            xa, ya = zip(*([(0.0, 0.0)] + ax_pts + [(1.0, 1.0)]))
            axes[0].plot(xa, ya, ls=":", color=line.get_color(), label=f"{name}, whole alarm (AUC {a['detection_auc']:.2f})")
        for ax, b in zip(axes[1:], ("left", "middle", "right")):
            r = d["recognition"][b]
            if r["auc"] is not None and recognises:
                ax.plot(r["fpr"], r["tpr"], color=line.get_color(), label=f"{name} (AUC {r['auc']:.2f})")
    titles = ("detection (across α)", "recognition: left", "recognition: middle", "recognition: right")
    for ax, title in zip(axes, titles):
        ax.plot([0, 1], [0, 1], color="0.8", lw=1, ls="--")
        ax.set(title=title, xlabel="false positive rate", ylabel="true positive rate", xlim=(0, 1), ylim=(0, 1.02))
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6.5, loc="lower right")
        else:  # no detector had both positives and negatives in this bin
            ax.text(0.5, 0.5, "no positives here", ha="center", color="0.5")
    fig.suptitle(f"the paper's protocol: {report['n']} trajectories of 10 s, failure at 8 s")
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buf.getvalue())
