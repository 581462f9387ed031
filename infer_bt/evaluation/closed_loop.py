"""The policy alone (no tree, no detection) driving held-out worlds: does it follow the path?"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..data.collect import episode_world
from ..ood.policy import OODAwarePolicy
from ..sim.robot import SimRobot


def drive_policy(policy: OODAwarePolicy, kind: str, seed: int, length_m: float = 100.0, style: str | None = None,
                 time_factor: float = 4.0) -> dict:
    """One held-out run of ``length_m`` through a ``kind`` segment (test split); returns what happened. A
    goal-conditioned policy follows the route's goal views (`SimRobot.route_goal_views`, its trained spacing)."""
    kinds = ("corridor", "plaza", "park")
    spec, wseed = episode_world(2000 + seed, "test", kinds.index(kind), style, length_m + 5.0, 8.0)
    rig = policy.model.cfg.rig()
    robot = SimRobot(spec, seed=wseed, rig=rig)
    policy.reset()
    chain = None
    if getattr(policy, "goal_conditioned", False):
        chain = policy.follow_goal_views(*robot.route_goal_views(policy.model.cfg.goals_every_m, 0.0, length_m))
    max_t = length_m * time_factor
    lateral = []
    while robot.s < length_m and robot.t < max_t and robot.collision is None:
        p = policy.step(robot.observe())
        robot.command(*p.action)
        lateral.append(abs(robot.lateral))
    return {
        "kind": kind, "seed": seed, "style": spec.style, "reached": bool(robot.s >= length_m and robot.collision is None),
        "s_m": round(float(robot.s), 1), "t_s": round(robot.t, 1),
        "collision": robot.collision.kind if robot.collision else None,
        "mean_abs_lateral_m": round(float(np.mean(lateral)), 3) if lateral else None,
        **({"goals": len(chain), "goals_passed": chain.advances} if chain is not None else {}),
    }


def closed_loop(policy: OODAwarePolicy, seeds: int = 10, length_m: float = 100.0,
                on_run: Callable[[dict], None] | None = None) -> dict:
    runs = []
    for kind in ("corridor", "plaza", "park"):
        for seed in range(seeds):
            r = drive_policy(policy, kind, seed, length_m)
            runs.append(r)
            if on_run:
                on_run(r)
    summary = {k: sum(r["reached"] for r in runs if r["kind"] == k) for k in ("corridor", "plaza", "park")}
    return {"length_m": length_m, "seeds": seeds, "reached": summary, "runs": runs}
