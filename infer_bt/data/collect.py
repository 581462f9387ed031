"""Collecting expert demonstrations in seeded worlds."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..sim.expert import DartNoise, Expert, ExpertConfig
from ..sim.render import CameraRig
from ..sim.robot import SimRobot
from ..sim.spec import SegmentSpec, WorldSpec
from ..sim.style import FAMILIAR_STYLES
from ..workers import JobError, run_jobs
from .episodes import FORMAT_VERSION, Episode, read_manifest, save_episode, write_manifest

SPLIT_STREAM = {"train": 0, "calibration": 1, "test": 2}
KINDS = ("corridor", "plaza", "park")


def episode_world(seed: int, split: str, index: int, style: str | None, length_m: float,
                  pedestrians_per_100m: float, corridor_turns: int | None = None) -> tuple[WorldSpec, int]:
    """The world of one episode: kind, style and layout seed drawn from (seed, split, index). ``corridor_turns``
    gives every corridor that many 90° corners (as many as its length holds; default: seeded, 0 to that many)."""
    rng = np.random.default_rng([seed, SPLIT_STREAM[split], index])
    kind = KINDS[index % len(KINDS)]  # balanced over segment kinds
    chosen = style or FAMILIAR_STYLES[int(rng.integers(len(FAMILIAR_STYLES)))]
    turns = corridor_turns if kind == "corridor" else None
    spec = WorldSpec(style=chosen, segments=[SegmentSpec(kind=kind, length_m=length_m, turns=turns,
                                                         pedestrians_per_100m=pedestrians_per_100m)])
    return spec, int(rng.integers(2**31))


def record_episode(spec: WorldSpec, world_seed: int, steps: int, rig: CameraRig, dart: bool = True, policy=None,
                   depth: bool = False, goals_every_m: float | None = None) -> Episode:
    """Drive the expert (with DART noise on the executed action) for up to ``steps`` control periods.

    With ``policy`` (an OODAwarePolicy) the policy drives instead (no noise; the expert's action is still the label),
    and a collision ends the episode: these are *rollouts*, the nominal trajectories of the deployed policy, which is
    what a conformal band should be calibrated on (the policy visits states the expert never does, e.g. at corners).
    A goal-conditioned policy follows the route's goal views (every ``goals_every_m``, default its own spacing).
    ``depth`` also stores the proximity labels (``inv_depth``, for ``PolicyConfig.depth_weight``).
    ``goals_every_m`` also stores the route's goal chain (`SimRobot.route_goal_views`), for goal-conditioned policies.
    """
    robot = SimRobot(spec, seed=world_seed, rig=rig, depth_labels=depth)
    expert = Expert(robot.world.route)
    if policy is not None:
        policy.reset()
    chain = None
    if policy is not None and getattr(policy, "goal_conditioned", False):  # it steers by the route's goal views
        chain = robot.route_goal_views(goals_every_m or policy.model.cfg.goals_every_m)
        policy.follow_goal_views(*chain)
    noise = DartNoise(np.random.default_rng([world_seed, 4]))
    rows: dict[str, list] = {k: [] for k in ("images", "expert", "executed", "pose", "s", "lateral", "pedestrian_m", "inv_depth")}
    end = robot.world.route.length - 1.0
    for _ in range(steps):
        obs = robot.observe()
        a = expert.act(obs.pose, robot.pedestrian_states())
        if policy is not None:
            ex = policy.step(obs).action
        else:
            ex = noise(a, expert.cfg.v_nominal) if dart else a
        rows["images"].append(obs.images)
        rows["expert"].append(a)
        rows["executed"].append(robot.limits.clamp(*ex))
        rows["pose"].append(obs.pose)
        rows["s"].append(obs.extras["s"])
        rows["lateral"].append(obs.extras["lateral"])
        rows["pedestrian_m"].append(obs.extras["nearest_pedestrian_m"])
        rows["inv_depth"].append(obs.extras["inv_depth"])
        robot.command(*ex)
        if robot.collision is not None and policy is not None:
            break
        if robot.collision is not None:
            raise RuntimeError(f"expert collided with {robot.collision.kind} (seed {world_seed}); demonstrations must be collision-free")
        if robot.s >= end:
            break
    goals = (chain if chain is not None else robot.route_goal_views(goals_every_m)) if goals_every_m else (None, None)
    meta = {"seed": world_seed, "style": spec.style, "segments": [s.model_dump() for s in spec.segments], "frames": len(rows["expert"])}
    return Episode(
        images=np.stack(rows["images"]),
        expert=np.array(rows["expert"], np.float32),
        executed=np.array(rows["executed"], np.float32),
        pose=np.array(rows["pose"], np.float32),
        s=np.array(rows["s"], np.float32),
        lateral=np.array(rows["lateral"], np.float32),
        pedestrian_m=np.array(rows["pedestrian_m"], np.float32),
        meta=meta,
        inv_depth=np.stack(rows["inv_depth"]) if depth else None,
        goal_images=goals[0],
        goal_s=goals[1],
    )


@dataclass(frozen=True)
class _EpisodeJob:
    index: int
    seed: int
    split: str
    style: str | None
    steps: int
    rig: CameraRig
    length_m: float
    pedestrians_per_100m: float
    depth: bool
    goals_every_m: float | None
    out: str
    driver: str | None  # "policy:NAME" for rollouts, None for the expert
    corridor_turns: int | None = None
    load_policy: Callable[[str], object] | None = None  # a module-level function (pickled by name for workers)


_LOCAL: dict[str, object] = {}  # the caller's own policy, by name, while `collect` runs its jobs in this process


def record_job(job: _EpisodeJob) -> dict:
    """Record and save one episode (a `workers.run_jobs` job); returns its manifest entry."""
    policy = None
    if job.driver is not None:
        name = job.driver.split(":", 1)[-1]
        policy = _LOCAL[name] if name in _LOCAL else job.load_policy(name)
    spec, world_seed = episode_world(job.seed, job.split, job.index, job.style, job.length_m, job.pedestrians_per_100m,
                                      job.corridor_turns)
    ep = record_episode(spec, world_seed, job.steps, job.rig, policy=policy, depth=job.depth,
                        goals_every_m=job.goals_every_m)
    name = f"episodes/ep_{job.index:06d}.npz"
    digest = save_episode(Path(job.out) / name, ep)
    return {"index": job.index, "file": name, "seed": world_seed, "style": spec.style, "kind": spec.segments[0].kind,
            "frames": len(ep), "sha256": digest}


def collect(
    out: str | Path,
    episodes: int,
    seed: int,
    split: str = "train",
    style: str | None = None,
    steps: int = 300,
    rig: CameraRig | None = None,
    length_m: float = 28.0,
    pedestrians_per_100m: float = 20.0,
    on_episode: Callable[[int, dict], None] | None = None,
    policy=None,
    driver: str = "expert",
    load_policy: Callable[[str], object] | None = None,
    depth: bool = False,
    workers: int = 1,
    threads: int = 1,
    goals_every_m: float | None = None,
    corridor_turns: int | None = None,
) -> dict:
    """Collect ``episodes`` demonstrations into ``out``; resumes a matching interrupted collection.

    ``policy`` (with ``driver`` naming it, e.g. ``policy:default``) collects rollouts of that policy instead; worker
    processes load it by name with ``load_policy`` (a module-level function, e.g. `ood.policy.shared_policy`).
    ``workers`` local processes record episodes in parallel (`workers.run_jobs`); the dataset is the same byte for
    byte. ``goals_every_m`` also stores each route's goal chain (for goal-conditioned policies). ``corridor_turns``
    gives every corridor episode that many corners (`episode_world`).
    ``on_episode(index, entry)`` is called with each episode's manifest entry as it is saved.

    Returns the final manifest.
    """
    out = Path(out)
    rig = rig or CameraRig()
    config = {
        "rig": rig.to_dict(), "expert": asdict(ExpertConfig()), "steps": steps, "length_m": length_m,
        "pedestrians_per_100m": pedestrians_per_100m, "dart": {"sigma_v": 0.08, "sigma_omega": 0.2, "tau_s": 0.7},
    }
    if policy is not None:
        config["driver"] = driver  # additive: expert collections keep their earlier config (and digest)
    if depth:
        config["depth"] = True  # likewise: collections without depth labels are byte-identical to earlier ones
    if goals_every_m:
        config["goals_every_m"] = float(goals_every_m)
    if corridor_turns is not None:
        config["corridor_turns"] = int(corridor_turns)  # additive, as above
    if (out / "manifest.json").exists():
        manifest = read_manifest(out)
        same = (manifest["seed"], manifest["split"], manifest["style"], manifest["config"]) == \
            (seed, split, style, json.loads(json.dumps(config)))
        if not same:
            raise ValueError(f"{out} holds a different collection (seed/split/style/config); choose another --out")
    else:
        manifest = {"format_version": FORMAT_VERSION, "seed": seed, "split": split, "style": style, "config": config, "episodes": []}
    done = {e["index"] for e in manifest["episodes"]}
    jobs = [_EpisodeJob(i, seed, split, style, steps, rig, length_m, pedestrians_per_100m, depth,
                        goals_every_m or None, str(out), driver if policy is not None else None, corridor_turns,
                        load_policy)
            for i in range(episodes) if i not in done]

    def finished(k: int, entry) -> None:
        if isinstance(entry, JobError):
            raise RuntimeError(f"episode {jobs[k].index}: {entry}") from None
        manifest["episodes"].append(entry)
        manifest["episodes"].sort(key=lambda e: e["index"])  # the same manifest whatever order workers finish in
        write_manifest(out, manifest)
        if on_episode:
            on_episode(entry["index"], entry)

    if policy is not None and workers > 1 and load_policy is None:
        raise ValueError("collecting rollouts on worker processes needs load_policy (to load the policy by name)")
    local = {driver.split(":", 1)[-1]: policy} if policy is not None else {}
    _LOCAL.update(local)  # this process's episodes use the caller's policy; workers load it by name
    try:
        run_jobs(record_job, jobs, workers=workers, threads=threads, on_done=finished)
    finally:
        for k in local:
            _LOCAL.pop(k, None)
    write_manifest(out, manifest)
    return manifest
