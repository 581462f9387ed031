"""The IL-OOD policy leaf and the end of a recovery."""


from typing import Annotated

import numpy as np
from py_trees.common import Status
from py_trees.ports import PortInformation

from ..ood.perception import Perception
from ..recovery.action_buffer import ActionBuffer
from ..recovery.leg_path import LegPath
from ..recovery.memory import RecoveryMemory
from ..robot import CONTROL_DT
from ..tree_parameters import tunable
from .base import ServiceBehaviour


class FollowPolicy(ServiceBehaviour):
    """Send the policy's action for this tick and cache it for backtracking.

    What is cached is the command actually sent (after the platform limits), so a backtrack undoes the real motion.
    ``odometer_m`` counts the distance driven under the policy; the recovery retry resets its count once navigation
    has made real progress by it.

    Args:
        caution_v: forward speed cap (m/s) while a sudden onset has been seen but detection is not yet confirmed
            (``suspect``, from InDistribution): the debounce costs ``n_consecutive`` ticks, and a pedestrian stepping
            in close must not be driven into meanwhile (NF3: 0.6 handled with the cap, 0.4 without). Not applied
            while passing beside something in a grace stretch. None: no cap.
        return_off_m: while the pose lies farther than this from the leg's path (``/leg_path``), the turn steers
            back toward the path `RETURN_AHEAD_M` ahead, at most `RETURN_V`, until the pose is within half as far
            (the policy, off its path after a sidestep, may follow what it sees away from it). 0: off.
    """

    RETURN_AHEAD_M = 3.0
    RETURN_V = 0.5
    RETURN_GAIN = 1.5  # rad/s of turn per rad of bearing to the path ahead

    INPUT_PORTS = {
        "perception": PortInformation(Perception, description="from Perceive"),
        "action_buffer": PortInformation(ActionBuffer, description="commands of normal navigation (written by the runner)"),
        "suspect": PortInformation(bool, description="from InDistribution", default_value=False),
        "pose": PortInformation(np.ndarray, description="from Perceive", required=False),
        "leg_path": PortInformation(LegPath, description="the leg's path, written by the runner", required=False),
    }
    OUTPUT_PORTS = {"odometer_m": PortInformation(float, description="distance driven under the policy", default_value=0.0)}
    DEFAULT_KEYS = {"perception": "/perception", "action_buffer": "/action_buffer", "odometer_m": "/odometer_m",
                    "suspect": "/suspect", "pose": "/pose", "leg_path": "/leg_path"}
    STATUSES = "RUNNING (navigating) every tick; FAILURE if no perception is available"

    def __init__(self, name: str, services, caution_v: Annotated[float, tunable("caution_v")] | None = None,
                 return_off_m: Annotated[float, tunable("return_off_m")] = 0.0, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if caution_v is not None and caution_v < 0:
            raise ValueError("caution_v must be >= 0")
        self.caution_v = caution_v
        self.return_off_m = return_off_m
        self.returning = False

    def _back_to_path(self, v: float, w: float) -> tuple[float, float, str]:
        """The command steered back toward the leg's path when the pose has strayed from it (`return_off_m`)."""
        pose, path = self.read("pose"), self.read("leg_path")
        if self.return_off_m <= 0 or pose is None or path is None:
            return v, w, ""
        _, lateral = path.locate(pose)
        off = abs(lateral)
        self.returning = off > self.return_off_m or (self.returning and off > self.return_off_m / 2)
        if not self.returning:
            return v, w, ""
        bearing = path.bearing_ahead(pose, self.RETURN_AHEAD_M)
        w = float(np.clip(self.RETURN_GAIN * bearing, -self.robot.limits.omega_max, self.robot.limits.omega_max))
        return min(v, self.RETURN_V), w, f" (back to the route: {off:.1f} m off it)"

    def update(self) -> Status:
        p = self.read("perception")
        if p is None:
            self.feedback_message = "no perception"
            return Status.FAILURE
        v, w = p.action
        cap = self.caution_v
        cautious = cap is not None and bool(self.read("suspect", False))
        if cap is not None and cautious:
            v = min(v, cap)
        v, w, back = self._back_to_path(v, w)
        self.robot.command(v, w)
        v, w = self.robot.last_command
        buf = self.read("action_buffer")
        if buf is not None:
            buf.push(v, w)
        self._set_output("odometer_m", self.last("odometer_m", 0.0) + abs(v) * CONTROL_DT)
        self.feedback_message = f"v {v:.2f} m/s, ω {w:.2f} rad/s" + (" (cautious: a sudden onset)" if cautious else "") \
            + back
        return Status.RUNNING


class ResumeNavigation(ServiceBehaviour):
    """End a recovery: clear the detection latch and reset the policy's state and the band's time index.

    ``grace_m`` opens a stretch of driving in which OOD that lies only beside the robot (one side bin, middle clear)
    does not start a new detection — the robot is passing what it turned away from. Anything ahead, or not
    localised, still does.

    It also marks the recovery's entries in the `RecoveryMemory` as ended, so a detection near them later is a
    revisit (`TriedHere`'s ``revisit``).

    Args:
        grace_m: path length of the grace stretch (0: none).
    """

    INPUT_PORTS = {"odometer_m": PortInformation(float, description="from FollowPolicy", default_value=0.0),
                   "recovery_memory": PortInformation(RecoveryMemory, description="its entries are marked as ended",
                                                      required=False)}
    OUTPUT_PORTS = {
        "recovering": PortInformation(bool, description="cleared here", default_value=False),
        "grace_until_m": PortInformation(float, description="odometer reading where the grace ends", default_value=-1.0),
    }
    DEFAULT_KEYS = {"recovering": "/recovering", "odometer_m": "/odometer_m", "grace_until_m": "/grace_until_m",
                    "recovery_memory": "/recovery_memory"}
    STATUSES = "SUCCESS"

    def __init__(self, name: str, services, grace_m: Annotated[float, tunable("grace_m")], **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        self.grace_m = grace_m

    def update(self) -> Status:
        self._set_output("recovering", False)
        self._set_output("grace_until_m", float(self.read("odometer_m", 0.0)) + self.grace_m if self.grace_m > 0 else -1.0)
        self.services.policy.reset()
        memory = self.read("recovery_memory")
        if memory is not None:
            memory.resumed()
        self.services.event("recovered")
        self.feedback_message = "resumed navigation"
        return Status.SUCCESS
