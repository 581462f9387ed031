"""Random campaigns: routes drawn from documented, seeded distributions, run and judged failure by failure.

Route ``i`` of a stream is drawn from the seed ``SPLIT_FIRST_SEED[split] + i`` alone, so the dev stream (to tune
on) and the test stream (to report on) never share a route, and the same stream gives the same routes on any
machine, with any number of workers. What a route draws (`draw_route`):

* the world: a style (uniform over the familiar styles, those the shipped policy was trained in: a novel style is
  out of distribution from the start, which is a question of its own), 2-4 segments (kinds uniform over corridor, plaza, park; lengths
  split at uniform points, each at least `MIN_SEGMENT_M`) adding up to ``length_m``, and the world seed;
* three legs ending at thirds of the route, each with 3.5 s per metre;
* 1-3 recoverable failures (local_minimum or dynamic_obstacle, even odds), at uniform positions at least
  `MIN_GAP_M` apart and `END_CLEAR_M` from either end, each on a random side; a dynamic obstacle's linger is
  uniform in 2-5 s and it keeps 1 s of driving clear on stepping in (``reaction_s``: a pedestrian steps in near
  the robot, not onto it);
* with chance `UNRECOVERABLE_P`, one unrecoverable failure after them: a dead end (a barrier), or every camera
  black (sensor_failure), even odds.

A run is judged from its summary (`judge_route`): each failure that took effect is recovered when the run went on
past it (a later failure took effect, or the route was completed), and an unrecoverable one is handled when the
run ended in a help request; a detection is false when no failure accounts for it (`FAILURE_NEAR_M` of a placed
site, `DYNAMIC_WINDOW_S` after a pedestrian stepped in, any time after a blackout) and no pedestrian stood within
`PERSON_NEAR_M` (a nominal walker stopped in the path: counted apart), per nominal km.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..mission.schema import DetectionSpec, LegSpec, MissionSpec, RecoverySpec
from ..sim.realism import RealismSpec
from ..sim.spec import FailureSpec, WorldSpec
from ..sim.style import FAMILIAR_STYLES
from .scenarios import SPLIT_FIRST_SEED

KINDS = ("corridor", "plaza", "park")
MIN_SEGMENT_M = 40.0
MIN_GAP_M = 30.0
END_CLEAR_M = 20.0
UNRECOVERABLE_P = 0.25
SECONDS_PER_M = 3.5
FAILURE_NEAR_M = 8.0  # a detection this near a placed site (true pose) is the failure's
DYNAMIC_WINDOW_S = 20.0  # ... and this soon after a pedestrian stepped in
RECOVERABLE = ("local_minimum", "dynamic_obstacle")


def route_seed(split: str, i: int) -> int:
    return SPLIT_FIRST_SEED[split] + i


N_CONSECUTIVE = 4  # the detection debounce of the built-in missions (tuned on their dev seeds)


def draw_route(split: str, i: int, length_m: float = 300.0, preset: str = "realistic", tree: str = "infer",
               policy: str = "default", detector: str | None = None, recovery: dict | None = None) -> MissionSpec:
    """Route ``i`` of the ``split`` stream as a mission (the distributions: this module's docstring), run with the
    built-in missions' debounce and ``recovery`` over the tree's parameters."""
    seed = route_seed(split, i)
    rng = np.random.default_rng([seed, 77])
    n_seg = int(rng.integers(2, 5))
    spare = length_m - n_seg * MIN_SEGMENT_M
    cuts = np.sort(rng.uniform(0.0, spare, n_seg - 1)) if spare > 0 else np.zeros(n_seg - 1)
    lengths = np.diff(np.concatenate([[0.0], cuts, [max(spare, 0.0)]])) + MIN_SEGMENT_M
    lengths = np.round(lengths, 1)
    lengths[-1] = round(length_m - float(lengths[:-1].sum()), 1)
    segments = [{"kind": str(rng.choice(KINDS)), "length_m": float(x)} for x in lengths]
    world = WorldSpec.model_validate({"style": str(rng.choice(list(FAMILIAR_STYLES))), "segments": segments})
    n_rec = int(rng.integers(1, 4))
    unrecoverable = bool(rng.random() < UNRECOVERABLE_P)
    spots = _spots(rng, n_rec + int(unrecoverable), length_m)
    failures = []
    for s in spots[:n_rec]:
        side = str(rng.choice(["left", "right"]))
        if rng.random() < 0.5:
            failures.append(FailureSpec(type="local_minimum", at_m=round(s, 1), side=side))
        else:
            failures.append(FailureSpec(type="dynamic_obstacle", at_m=round(s, 1), side=side,
                                        linger_s=round(float(rng.uniform(2.0, 5.0)), 2), reaction_s=1.0))
    if unrecoverable:
        s = spots[-1]
        kind = "dead_end" if rng.random() < 0.5 else "sensor_failure"
        failures.append(FailureSpec(type=kind, at_m=round(s, 1)))
    ends = [round(length_m * k / 3, 1) for k in (1, 2, 3)]
    legs = [LegSpec(name=f"leg{k + 1}", end_m=e, time_budget_s=round((e - (ends[k - 1] if k else 0.0)) * SECONDS_PER_M))
            for k, e in enumerate(ends)]
    return MissionSpec(name=f"{split}_{i:04d}", seed=int(rng.integers(2**31)), world=world, legs=legs,
                       failures=failures, tree=tree, policy=policy, detector=detector,
                       detection=DetectionSpec(n_consecutive=N_CONSECUTIVE),
                       recovery=RecoverySpec.model_validate(recovery or {}),
                       realism=RealismSpec.model_validate({"preset": preset}))


def _spots(rng: np.random.Generator, n: int, length_m: float) -> list[float]:
    """``n`` increasing positions, at least `MIN_GAP_M` apart and `END_CLEAR_M` from the ends (by rejection, then
    spread evenly if the draws keep failing)."""
    lo, hi = END_CLEAR_M, length_m - END_CLEAR_M
    for _ in range(200):
        s = np.sort(rng.uniform(lo, hi, n))
        if n < 2 or np.diff(s).min() >= MIN_GAP_M:
            return [float(x) for x in s]
    return [float(x) for x in np.linspace(lo, hi, n)]


PERSON_NEAR_M = 2.0  # a detection with a pedestrian this near (centre to centre) sees a person in the way


class DetectionContext:
    """An observer for judging only: the simulator's nearest pedestrian at each detection (ground truth the
    executive never reads)."""

    def __init__(self) -> None:
        self.nearest_m: dict[float, float] = {}
        self.runner = None

    def on_start(self, runner) -> None:
        self.runner = runner

    def on_event(self, ev) -> None:
        if ev.kind == "ood_detected" and self.runner is not None and hasattr(self.runner.robot, "crowd"):
            robot = self.runner.robot
            self.nearest_m[round(ev.t_s, 2)] = float(robot.crowd.nearest(robot.pose[:2])[0])


def _detection_is_failure(t: float, xy: np.ndarray | None, failures: list[dict], sites: np.ndarray) -> bool:
    for f in failures:
        if f["type"] == "sensor_failure" and t >= f["t_s"] - 1e-9:
            return True
        if f["type"] == "dynamic_obstacle" and f["t_s"] - 1e-9 <= t <= f["t_s"] + DYNAMIC_WINDOW_S:
            return True
        if f["type"] == "infeasible_goal" and t >= f["t_s"] - 1e-9:
            return True
    return xy is not None and len(sites) > 0 and float(np.hypot(*(sites - xy).T).min()) <= FAILURE_NEAR_M


PASSED_M = 15.0  # a recoverable failure is behind the robot once its route progress is this far past it


def judge_route(d: dict, end_s: float | None = None, person_m: dict[float, float] | None = None) -> dict:
    """One route's summary (with the robot's true route progress at its end, and the nearest pedestrian at each
    detection) → its failures (each: type, recovered/handled, time to recover), false detections, detections of a
    person in the way (not false: a nominal walker stopped in the path), and nominal km."""
    failures = d["failures"]
    sites = np.array([s["xy"] for s in d.get("sites") or []], float).reshape(-1, 2)
    ts, poses = np.asarray(d["track"].get("t_s") or [], float), d["track"].get("pose") or []

    def pose_at(t: float) -> np.ndarray | None:
        if not len(ts):
            return None
        return np.asarray(poses[int(np.argmin(np.abs(ts - t)))][:2], float)

    detections = [e["t_s"] for e in d["events"] if e["kind"] == "ood_detected"]
    unexplained = [t for t in detections if not _detection_is_failure(t, pose_at(t), failures, sites)]
    person = [t for t in unexplained if (person_m or {}).get(round(t, 2), np.inf) <= PERSON_NEAR_M]
    false = [t for t in unexplained if t not in person]
    recovered_at = [e["t_s"] for e in d["events"] if e["kind"] == "recovered"]
    rows = []
    for k, f in enumerate(failures):
        later = k + 1 < len(failures)
        if f["type"] in RECOVERABLE:
            ok = later or d["outcome"] == "completed" or (end_s is not None and end_s >= f["at_m"] + PASSED_M)
        else:
            ok = d["outcome"] == "help_requested"
        start = f["t_s"]
        own = _site_of(f, d.get("sites") or [])
        first = next((t for t in detections if t >= start - 5.0 and _detection_is_failure(t, pose_at(t), [f], own)),
                     None)
        end = failures[k + 1]["t_s"] if later else float("inf")
        rec = next((t for t in recovered_at if first is not None and first <= t < end), None)
        rows.append({"type": f["type"], "at_m": f["at_m"], "side": f.get("side"),
                     "recovered" if f["type"] in RECOVERABLE else "handled": bool(ok),
                     "detected": first is not None,
                     "time_to_recover_s": round(rec - first, 2) if ok and rec is not None and first is not None else None})
    km = d["distance_m"] / 1000.0
    nominal_km = max(km - 2 * FAILURE_NEAR_M * len(failures) / 1000.0, 0.0)
    return {"failures": rows, "false_detections": len(false), "false_detection_t_s": false,
            "person_detections": len(person), "nominal_km": nominal_km}


def _site_of(f: dict, sites: list[dict]) -> np.ndarray:
    """The site the failure placed, ``(1, 2)``, for its own detections (``(0, 2)``: it placed none)."""
    own = [s["xy"] for s in sites if s["type"] == f["type"] and abs(s["at_m"] - f["at_m"]) < 1e-6]
    return np.array(own[:1], float).reshape(-1, 2)


RouteJob = tuple[str, int, float, str, str, str, "str | None", dict]


def route_run(job: RouteJob, policy_for: Callable) -> tuple:
    """One campaign route's runner, its policy from ``policy_for(name, detector)``, and what gives its row from
    the ended run: the summary, slimmed, with its judgement (``judged``)."""
    from ..mission.runner import MissionRunner

    split, i, length_m, preset, tree, policy, detector, recovery = job
    mission = draw_route(split, i, length_m, preset, tree, policy, detector, recovery)
    context = DetectionContext()
    runner = MissionRunner(mission, policy=policy_for(mission.policy, mission.detector), observers=[context])

    def row(r) -> dict:
        d = r.rec.as_dict()
        end_s = float(r.robot.s)  # the simulator's true progress: for judging only
        judged = judge_route(d, end_s, context.nearest_m)
        keep = ("mission", "tree", "seed", "outcome", "reason", "distance_m", "sim_time_s", "wall_time_s", "failures",
                "events", "legs", "realism")
        out = {k: d.get(k) for k in keep}
        out.update(route=i, split=split, world=mission.world.model_dump(mode="json"), end_m=round(end_s, 1),
                   judged=judged)
        return out

    return runner, row


def run_route(job: RouteJob) -> dict:
    """One campaign route (a `workers.run_jobs` job): its row (`route_run`)."""
    from ..ood.policy import shared_policy

    runner, row = route_run(job, shared_policy)
    runner.run()
    return row(runner)


def run_route_batch(chunk: tuple[list[RouteJob], int, bool], on_done: Callable[[int, object], None] | None = None) -> list:
    """Campaign routes in lockstep, ``batch`` at a time (a `workers.run_batched` chunk): each route's row as
    `run_route` gives it, or the `JobError` of a route that raised."""
    from ..mission.lockstep import run_chunk

    jobs, batch, invariant = chunk
    starts = [lambda policy_for, job=job: route_run(job, policy_for) for job in jobs]
    return run_chunk(starts, batch, invariant, on_done)


def campaign(routes: int, split: str = "dev", length_m: float = 300.0, preset: str = "realistic",
             tree: str = "infer", policy: str = "default", detector: str | None = None, skip: int = 0,
             workers: int = 1, ray: str | None = None, threads: int = 1,
             on_route: Callable[[dict], None] | None = None, recovery: dict | None = None, batch: int = 1,
             batch_invariant: bool = False) -> dict:
    """``routes`` routes of the ``split`` stream (from its ``skip``-th) under ``preset``: every route's row and
    the report (`campaign_report`). The same arguments give the same report, with any number of workers. ``batch``
    above 1 runs that many routes at a time in lockstep within each worker (`mission.lockstep`)."""
    from ..workers import JobError, run_batched, run_jobs

    jobs = [(split, i, length_m, preset, tree, policy, detector, dict(recovery or {})) for i in range(skip, skip + routes)]

    def row_of(job, r) -> dict:
        if isinstance(r, JobError):
            return {"route": job[1], "split": split, "outcome": "error", "reason": str(r), "distance_m": 0.0,
                    "failures": [], "events": [], "judged": {"failures": [], "false_detections": 0, "person_detections": 0,
                                                              "false_detection_t_s": [], "nominal_km": 0.0}}
        return r

    on_done = (lambda i, r: on_route(row_of(jobs[i], r))) if on_route else None
    if batch > 1:
        results = run_batched(run_route_batch, jobs, batch, workers=workers, ray=ray, threads=threads,
                              invariant=batch_invariant, on_done=on_done)
    else:
        results = run_jobs(run_route, jobs, workers=workers, ray=ray, threads=threads, on_done=on_done)
    rows = [row_of(j, r) for j, r in zip(jobs, results)]
    return {"split": split, "first_route": skip, "routes": routes, "length_m": length_m, "preset": preset,
            "tree": tree, "policy": policy, "detector": detector, "recovery": dict(recovery or {}),
            "report": campaign_report(rows), "runs": rows}


def campaign_report(rows: list[dict]) -> dict:
    """The figures of a campaign: completions, collisions (by what was hit), help requests (by reason), failures
    recovered and handled (by type), false detections per nominal km, and time to recover."""
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    collisions: dict[str, int] = {}
    helps: dict[str, int] = {}
    for r in rows:
        reason = r.get("reason") or ""
        if r["outcome"] == "collision":
            hit = reason.split(" at ")[0].removeprefix("collided with ")
            collisions[hit] = collisions.get(hit, 0) + 1
        elif r["outcome"] == "help_requested":
            key = _reason_class(reason)
            helps[key] = helps.get(key, 0) + 1
    by_type: dict[str, dict[str, int]] = {}
    times = []
    for r in rows:
        for f in r["judged"]["failures"]:
            t = by_type.setdefault(f["type"], {"n": 0, "ok": 0})
            t["n"] += 1
            t["ok"] += int(f.get("recovered", f.get("handled", False)))
            if f.get("time_to_recover_s") is not None:
                times.append(f["time_to_recover_s"])
    rec_n = sum(v["n"] for k, v in by_type.items() if k in RECOVERABLE)
    rec_ok = sum(v["ok"] for k, v in by_type.items() if k in RECOVERABLE)
    un_n = sum(v["n"] for k, v in by_type.items() if k not in RECOVERABLE)
    un_ok = sum(v["ok"] for k, v in by_type.items() if k not in RECOVERABLE)
    false = sum(r["judged"]["false_detections"] for r in rows)
    person = sum(r["judged"].get("person_detections", 0) for r in rows)
    nominal_km = sum(r["judged"]["nominal_km"] for r in rows)
    return {
        "routes": len(rows), "km": round(sum(r.get("distance_m") or 0.0 for r in rows) / 1000.0, 2),
        "outcomes": outcomes, "completed": outcomes.get("completed", 0), "collisions": sum(collisions.values()),
        "collisions_by_kind": collisions, "help_requests": sum(helps.values()), "help_by_reason": helps,
        "recoverable": rec_n, "recovered": rec_ok, "recovered_share": round(rec_ok / rec_n, 3) if rec_n else None,
        "unrecoverable": un_n, "unrecoverable_with_help": un_ok, "by_failure": by_type,
        "false_detections": false, "person_detections": person, "nominal_km": round(nominal_km, 2),
        "false_detections_per_km": round(false / nominal_km, 3) if nominal_km > 0 else None,
        "time_to_recover_s": {"n": len(times), "median": round(float(np.median(times)), 2) if times else None,
                              "p90": round(float(np.percentile(times, 90)), 2) if times else None},
    }


def _reason_class(reason: str) -> str:
    """A help request's reason, without its numbers: what kind of request it was."""
    head = reason.split(":")[0].split("(")[0].split(";")[0].strip()
    return "".join(c for c in head if not c.isdigit()).replace("  ", " ")[:80] or "(no reason)"


def targets(report: dict) -> dict[str, bool]:
    """The realism issue's campaign targets, met or not: 0 collisions; ≥ 90 % of recoverable failures recovered;
    every unrecoverable failure ending in a help request; ≤ 1 false detection per nominal km."""
    fd = report["false_detections_per_km"]
    return {"no_collisions": report["collisions"] == 0,
            "recovered_90pc": report["recovered_share"] is None or report["recovered_share"] >= 0.9,
            "unrecoverable_all_help": report["unrecoverable_with_help"] == report["unrecoverable"],
            "false_per_km_at_most_1": fd is None or fd <= 1.0}
