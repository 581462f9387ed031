"""`AuthorsRecovery`: the paper's authors' deployed recovery as one node, a thin client of `recovery.authors`."""

from __future__ import annotations

import numpy as np
from py_trees.common import Status
from py_trees.ports import PortInformation

from ..ood.perception import Perception
from ..recovery.action_buffer import ActionBuffer
from ..recovery.authors import BACKTRACK_STEPS, yaw_deg
from ..recovery.authors import AuthorsRecovery as Policy
from .base import ServiceBehaviour


class AuthorsRecovery(ServiceBehaviour):
    """The authors' recovery policy, one command a tick, from the detection to its end (`recovery.authors`).

    It starts from the perception of the tick it is entered on: the base it must get the KL below (the mean of the
    first 10 KLs of the alarm's 40-tick window, `Perception.base`), the yaw, and the last 20 cached commands. It
    ends SUCCESS when the KL is below the base, FAILURE when its backtrack or its rotation is used up (then the tree
    asks for help). It needs the authors' detector (``vib_kl_authors``): another detector's perception has no base.
    """

    ACTION = "authors_recovery"
    INPUT_PORTS = {
        "perception": PortInformation(Perception, description="from Perceive: the KL, the bands' counts, the base"),
        "pose": PortInformation(np.ndarray, description="from Perceive (the odometry's yaw)"),
        "action_buffer": PortInformation(ActionBuffer, description="the commands before the detection (the last 20 "
                                         "are replayed negated by a backtrack)", required=False),
    }
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"perception": "/perception", "pose": "/pose", "action_buffer": "/action_buffer"}
    STATUSES = "RUNNING while it turns or backs up; SUCCESS when the KL is below the base; FAILURE when used up"

    def initialise(self) -> None:
        p: Perception | None = self.read("perception")
        pose = self.read("pose")
        buf: ActionBuffer | None = self.read("action_buffer")
        cached = buf.take_reverse(max_ticks=BACKTRACK_STEPS)[::-1] if buf is not None else []
        cached = [(-v, -w) for v, w in cached]  # take_reverse gives the undoing commands; the authors cache the sent
        base = p.base if p is not None and p.base is not None else None
        self.policy = (Policy(base, yaw_deg(pose) if pose is not None else 0.0, cached)
                       if base is not None else None)
        self.services.event("recovery_action", self.ACTION)

    def update(self) -> Status:
        if self.policy is None:
            self.feedback_message = "no base to recover to: the authors' recovery needs the vib_kl_authors detector"
            return Status.FAILURE
        p: Perception = self.read("perception")
        status, (v, w) = self.policy.step(float(p.kl), p.bin_scores, yaw_deg(self.read("pose")))
        if status != "running":
            self.robot.stop()
            self.feedback_message = (f"KL {p.kl:.1f} below the base {self.policy.base:.1f}" if status == "done" else
                                     f"{self.policy.mode}: used up (backtrack {self.policy.backtrack_step}, "
                                     f"rotation {self.policy.rotate_step} ticks)")
            return Status.SUCCESS if status == "done" else Status.FAILURE
        self.robot.command(v, w)
        self.feedback_message = f"{self.policy.mode}: ({v:+.2f} m/s, {w:+.2f} rad/s), KL {p.kl:.1f} / {self.policy.base:.1f}"
        return Status.RUNNING
