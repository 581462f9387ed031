"""Running a mission with the privileged expert as the driver (the simulator's reference run).

This is the reference the policy is measured against: what a driver that sees the world's geometry does.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..sim.expert import Expert
from ..sim.robot import SimRobot
from .runner import leg_ends_m
from .schema import MissionSpec
from .summary import RunRecord, TraceWriter


def run_expert(
    mission: MissionSpec,
    seed: int | None = None,
    trace: str | Path | None = None,
    render: bool = False,
    on_tick: Callable[[SimRobot], None] | None = None,
) -> tuple[RunRecord, SimRobot]:
    """Drive the expert through ``mission``'s legs; failures are injected as the mission says.

    The expert has no failure handling: a blocked path ends in a collision or a timeout, which is what the
    executive exists to prevent. Ctrl-C stops the robot and ends the run as ``aborted``.
    """
    seed = mission.seed if seed is None else seed
    robot = SimRobot(mission.world, seed=seed, failures=mission.failures, render=render)
    expert = Expert(robot.world.route)
    rec = RunRecord(mission=mission.name, tree="expert", seed=seed, policy="expert")
    writer = TraceWriter(trace) if trace else None
    start = time.perf_counter()
    ends = leg_ends_m(mission, robot.world.route)
    leg_i, leg_t0 = 0, 0.0
    try:
        while True:
            obs = robot.observe()
            leg = mission.legs[leg_i]
            if obs.extras["s"] >= ends[leg_i]:
                rec.legs.append({"name": leg.name, "outcome": "completed", "time_s": round(robot.t - leg_t0, 2)})
                rec.event(robot.t, "leg_done", leg.name)
                leg_i, leg_t0 = leg_i + 1, robot.t
                if leg_i == len(mission.legs):
                    rec.outcome = "completed"
                    break
                continue
            if robot.t - leg_t0 > leg.time_budget_s:
                rec.legs.append({"name": leg.name, "outcome": "timeout", "time_s": round(robot.t - leg_t0, 2)})
                rec.outcome, rec.reason = "timeout", f"leg {leg.name!r} exceeded its {leg.time_budget_s:g} s budget"
                break
            v, w = expert.act(obs.pose, robot.pedestrian_states())
            robot.command(v, w)
            for ev in robot.pop_failure_events():
                rec.failures.append(ev.as_dict())
            if writer:
                writer.write({"tick": robot.ticks, "t_s": round(robot.t, 2), "pose": np.round(robot.pose, 4).tolist(),
                              "cmd": [round(c, 4) for c in robot.last_command], "kl": None, "bound": None, "ood": None,
                              "bin_scores": None, "bin_ood": None, "active": "Expert"})
            if on_tick:
                on_tick(robot)
            if robot.collision is not None:
                c = robot.collision
                rec.legs.append({"name": leg.name, "outcome": "collision", "time_s": round(robot.t - leg_t0, 2)})
                rec.event(c.t_s, "collision", c.kind)
                rec.outcome, rec.reason = "collision", f"collided with {c.kind} at t={c.t_s:.1f} s"
                break
    except KeyboardInterrupt:
        robot.stop()
        rec.outcome, rec.reason = "aborted", "interrupted by the user"
    finally:
        if writer:
            writer.close()
        rec.distance_m, rec.sim_time_s, rec.ticks = robot.distance_m, robot.t, robot.ticks
        rec.wall_time_s = time.perf_counter() - start
    return rec, robot
