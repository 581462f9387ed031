"""Scenario evaluation on the paper's protocol (Table II): Det. SR, Han. SR, time to recovery / get_help."""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..mission.runner import MissionRunner
from ..mission.schema import MissionSpec

RECOVERABLE = {"local_minimum", "dynamic_obstacle"}
# Seed streams: tune on dev, report on test. The test stream starts far from every seed the project tuned on.
SPLIT_FIRST_SEED = {"dev": 0, "test": 100_000}


def nominal_flags(d: dict, n: int = 3, clear_m: float = 6.0) -> list[float]:
    """Times at which the detector had been above the band for ``n`` ticks before any failure took effect and more
    than ``clear_m`` from every placed failure site — false detections on the nominal stretch (read from the track,
    so it counts for every tree, il_only included; seeing placed clutter a few metres early is not false)."""
    end = d["failures"][0]["t_s"] if d["failures"] else float("inf")
    sites = np.array([s["xy"] for s in d.get("sites") or []], float).reshape(-1, 2)
    poses = d["track"].get("pose")
    out, run = [], 0
    for i, (t, ood) in enumerate(zip(d["track"]["t_s"], d["track"]["ood"])):
        if t >= end:
            break
        run = run + 1 if ood else 0
        if run == n:
            near = len(sites) and poses is not None and np.hypot(*(sites - np.asarray(poses[i][:2])).T).min() <= clear_m
            if not near:
                out.append(t)
    return out


def _pose_at(d: dict, t: float) -> np.ndarray | None:
    ts, poses = d["track"].get("t_s"), d["track"].get("pose")
    if not ts or poses is None:
        return None
    return np.asarray(poses[int(np.argmin(np.abs(np.asarray(ts) - t)))][:2], float)


def score_run(d: dict, n: int = 3, clear_m: float = 6.0) -> dict:
    """Judge one run summary: detected at or after the failure — or, for placed clutter and barriers, within
    ``clear_m`` of the site before the robot reached it (seeing it early is detecting it); handled (recovered and
    completed for recoverable failures, get_help for irrecoverable ones, never a collision); seconds from that
    detection to the outcome; and the false detections (``n`` ticks above the band, as the mission debounces) before
    the failure."""
    false = nominal_flags(d, n, clear_m)
    if not d["failures"]:
        return {"type": None, "detected": False, "handled": d["outcome"] == "completed", "time_s": None,
                "false_detections": len(false)}
    f = d["failures"][0]
    site = next((np.asarray(x["xy"], float) for x in d.get("sites") or [] if x["type"] == f["type"]), None)

    def counts(t: float) -> bool:
        if t >= f["t_s"] - 1e-9:
            return True
        xy = _pose_at(d, t) if site is not None else None
        return xy is not None and float(np.hypot(*(site - xy))) <= clear_m

    det = next((e["t_s"] for e in d["events"] if e["kind"] == "ood_detected" and counts(e["t_s"])), None)
    recoverable = f["type"] in RECOVERABLE
    if recoverable:
        handled = det is not None and d["outcome"] == "completed"
        end = next((e["t_s"] for e in d["events"] if e["kind"] == "recovered" and det is not None and e["t_s"] >= det), None)
    else:
        handled = det is not None and d["outcome"] == "help_requested"
        end = d["help_s"]
    return {"type": f["type"], "detected": det is not None, "handled": bool(handled),
            "time_s": round(end - det, 2) if handled and end is not None else None, "false_detections": len(false)}


def scenario_run(job: tuple[MissionSpec, str, int], policy) -> tuple[MissionRunner, Callable[[MissionRunner], dict]]:
    """One evaluation run's runner, with ``policy``, and what gives its row from the ended run: the run summary,
    judged (``score``)."""
    mission, tree, seed = job
    runner = MissionRunner(mission, tree, seed, policy=policy)

    def row(r: MissionRunner) -> dict:
        d = r.rec.as_dict()
        d["score"] = score_run(d, n=r.n_consecutive or 1)
        return d

    return runner, row


def run_scenario(job: tuple[MissionSpec, str, int]) -> dict:
    """One evaluation run (a `workers.run_jobs` job): the run summary, judged (``score``)."""
    from ..ood.policy import shared_policy

    runner, row = scenario_run(job, shared_policy(job[0].policy, job[0].detector))
    runner.run()
    return row(runner)


def run_scenario_batch(chunk: tuple[list[tuple[MissionSpec, str, int]], int, bool],
                       on_done: Callable[[int, object], None] | None = None) -> list:
    """Evaluation runs in lockstep, ``batch`` at a time (a `workers.run_batched` chunk): each run's row as
    `run_scenario` gives it, or the `JobError` of a run that raised."""
    from ..mission.lockstep import run_chunk

    jobs, batch, invariant = chunk
    starts = [lambda policy_for, job=job: scenario_run(job, policy_for(job[0].policy, job[0].detector)) for job in jobs]
    return run_chunk(starts, batch, invariant, on_done)


def failed_run(mission: MissionSpec, tree: str, seed: int, error: object) -> dict:
    """The row of a run that could not be run at all (its worker failed): outcome ``error``, never handled."""
    return {"mission": mission.name, "tree": tree, "seed": seed, "outcome": "error", "reason": str(error), "events": [],
            "failures": [], "legs": [], "score": {"type": mission.failures[0].type if mission.failures else None,
                                                  "detected": False, "handled": False, "time_s": None,
                                                  "false_detections": 0}}


def evaluate(missions: list[MissionSpec], trees: list[str], seeds: int, policies: dict | None = None,
             on_run: Callable[[dict], None] | None = None, split: str = "dev", workers: int = 1,
             ray: str | None = None, threads: int = 1, skip: int = 0, batch: int = 1,
             batch_invariant: bool = False) -> dict:
    """Every (mission, tree, seed) run on ``seeds`` seeds of the ``split`` stream (from its ``skip``-th), and the
    table. The runs go to ``workers`` local processes or to Ray (`workers.run_jobs`); the result is the same, in the
    same order, for any number of workers. ``policies`` are already-loaded policies by name, used by runs in this
    process. ``batch`` above 1 runs that many at a time in lockstep within each worker, their steps in one forward
    (`mission.lockstep`; ``batch_invariant``: each stepped alone, bit for bit the serial runs)."""
    from ..ood.policy import sharing
    from ..workers import JobError, run_batched, run_jobs
    if skip < 0:
        raise ValueError("skip must be at least 0")
    first = SPLIT_FIRST_SEED[split] + skip
    jobs = [(m, tree, seed) for m in missions for tree in trees for seed in range(first, first + seeds)]

    def done(i: int, r) -> None:
        if on_run:
            on_run(r if not isinstance(r, JobError) else failed_run(*jobs[i], r))

    with sharing(policies or {}):  # runs in this process use the caller's policies; workers load their own
        if batch > 1:
            results = run_batched(run_scenario_batch, jobs, batch, workers=workers, ray=ray, threads=threads,
                                  invariant=batch_invariant, on_done=done)
        else:
            results = run_jobs(run_scenario, jobs, workers=workers, ray=ray, threads=threads, on_done=done)
    runs = [failed_run(*job, r) if isinstance(r, JobError) else r for job, r in zip(jobs, results)]
    table = []
    for m in missions:
        for tree in trees:
            rs = [r for (jm, jt, _), r in zip(jobs, runs) if jm is m and jt == tree]
            times = [r["score"]["time_s"] for r in rs if r["score"]["time_s"] is not None]
            outcomes = {o: sum(r["outcome"] == o for r in rs) for o in sorted({r["outcome"] for r in rs})}
            steps = [r["step_ms"] for r in rs if r.get("step_ms") is not None]
            table.append({"mission": m.name, "failure": m.failures[0].type if m.failures else None, "tree": tree,
                          "detector": next((r["detector"] for r in rs if r.get("detector")), m.detector), "n": len(rs),
                          "det_sr": round(float(np.mean([r["score"]["detected"] for r in rs])), 2),
                          "han_sr": round(float(np.mean([r["score"]["handled"] for r in rs])), 2),
                          "time_s": round(float(np.mean(times)), 2) if times else None, "outcomes": outcomes,
                          "runs_with_false_detection": sum(r["score"]["false_detections"] > 0 for r in rs),
                          "step_ms": round(float(np.median(steps)), 2) if steps else None})
    return {"seeds": seeds, "split": split, "first_seed": first, "trees": trees, "table": table, "runs": runs}


def table_rows(result: dict) -> list[tuple[str, ...]]:
    """failure, detector, tree, Det. SR, Han. SR, time, false detections, step latency, outcomes."""
    return [(r["failure"] or f"{r['mission']} (nominal)", r.get("detector") or "-", r["tree"], f"{r['det_sr']:.2f}",
             f"{r['han_sr']:.2f}", "-" if r["time_s"] is None else f"{r['time_s']:.2f}",
             f"{r['runs_with_false_detection']}/{r['n']}", "-" if r.get("step_ms") is None else f"{r['step_ms']:.1f}",
             ", ".join(f"{k} {v}" for k, v in r["outcomes"].items()))
            for r in result["table"]]
