"""The built-in simulator served as a ROS 2 robot: cameras and odometry out at 10 Hz, ``cmd_vel`` in.

In real time it steps once per control period of wall time with the latest command, and stops the robot when no
command has come for ``command_timeout_s``. In ``lockstep`` it steps once per command received, so the two-process
run (`infer-bt sim-serve --lockstep` and `infer-bt run --robot ros2`) is the in-process run, tick for tick. A zero
Twist is the executive's stop (`Robot.stop`: the simulator's hard stop), any other its command. Until a command
comes, the current observation is published again every ``republish_s``, so a subscriber that joins late still gets
it; its stamps are unchanged, so it is never taken for a new one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

from ..robot import CONTROL_DT
from ..sim.render import CameraRig
from ..sim.robot import SimRobot
from .dds import Node
from .messages import Image, Odometry, String, Twist, image_msg, odometry_msg
from .robot import Ros2Topics


@dataclass
class ServeResult:
    """How a serve ended: the periods stepped, the simulated time, why it stopped, the help request if one came."""

    ticks: int
    t_s: float
    reason: str
    help: str | None = None
    collision: str | None = None  # what the simulated robot hit, if it did (the executive cannot know)


def _result(robot: SimRobot, reason: str, help_reason: str | None = None) -> ServeResult:
    c = robot.collision
    return ServeResult(robot.ticks, robot.t, reason, help_reason, None if c is None else f"{c.kind} at {c.t_s:.1f} s")


def serve(mission, seed: int | None = None, lockstep: bool = False, topics: Ros2Topics | None = None,
          rig: CameraRig | None = None, node: Node | None = None, max_s: float | None = None,
          command_timeout_s: float = 0.5, idle_timeout_s: float = 30.0, republish_s: float = 0.2,
          should_stop: Callable[[], bool] = lambda: False) -> ServeResult:
    """Serve ``mission``'s world and failures until ``max_s`` of simulated time (default: the legs' budgets), a help
    request, ``idle_timeout_s`` of wall time without a command once commands have come, or ``should_stop()``."""
    topics = topics or Ros2Topics()
    node = node or Node()
    seed = mission.seed if seed is None else seed
    robot = SimRobot(mission.world, seed=seed, failures=mission.failures, rig=rig or CameraRig())
    cams = [node.publisher(t, Image, reliable=False) for t in topics.cameras]
    odom = node.publisher(topics.odom, Odometry, reliable=False)
    cmd = node.subscription(topics.cmd_vel, Twist, reliable=True, depth=100)
    helps = node.subscription(topics.help, String, reliable=True, depth=10)
    limit = max_s if max_s is not None else sum(leg.time_budget_s for leg in mission.legs) + 5.0

    def publish() -> None:
        obs = robot.observe()
        for pub, img, name in zip(cams, obs.images, topics.cameras):
            pub.write(image_msg(img, obs.t, name.strip("/").replace("/", "_")))
        v, w = robot.last_command
        odom.write(odometry_msg(obs.pose, v, w, obs.t))

    def apply(twist: Twist) -> None:
        v, w = twist.linear.x, twist.angular.z
        robot.stop() if v == 0.0 and w == 0.0 else robot.command(v, w)

    publish()
    last_pub = time.monotonic()
    last_cmd: float | None = None  # the idle timeout counts from the first command: an executive takes a while to start
    latest: Twist | None = None
    help_reason = None
    next_step = time.monotonic() + CONTROL_DT
    while robot.t < limit and not should_stop():
        got = cmd.take(N=100)
        for h in helps.take(N=10):
            help_reason = h.data
        now = time.monotonic()
        if got:
            last_cmd = now
        idle = last_cmd is not None and now - last_cmd > idle_timeout_s
        if lockstep:
            for twist in got:  # one period per command, in order
                apply(twist)
                publish()
                last_pub = time.monotonic()
            if help_reason is not None:
                return _result(robot, "help requested", help_reason)
            if not got:
                if idle:
                    return _result(robot, f"no command for {idle_timeout_s:g} s")
                if now - last_pub > republish_s:
                    publish()
                    last_pub = now
                time.sleep(0.0005)
            continue
        if got:
            latest = got[-1]
        if now >= next_step:  # real time: one period of wall time per step
            if latest is not None and last_cmd is not None and now - last_cmd <= command_timeout_s:
                apply(latest)
            else:
                robot.stop()  # no command within the timeout: the robot side stops
            publish()
            next_step += CONTROL_DT
            if help_reason is not None:
                return _result(robot, "help requested", help_reason)
            if idle:
                return _result(robot, f"no command for {idle_timeout_s:g} s")
        time.sleep(0.0005)
    return _result(robot, "the mission's time is over" if robot.t >= limit else "stopped")
