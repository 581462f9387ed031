"""`Perceive`: one policy step per tick, and the detection streaks the conditions debounce on."""


import time
from collections import deque
from typing import Annotated, Iterator

import numpy as np
import py_trees
from py_trees.common import Status
from py_trees.ports import PortInformation

from ..ood.perception import Perception
from ..tree_parameters import tunable
from .base import ServiceBehaviour
from .services import Services, StepRequest


def heat_centroid(heatmap: np.ndarray) -> float:
    """Column centroid of the heatmap's mass, −1 (left edge) … +1 (right edge); 0 for an empty or flat map."""
    mass = np.asarray(heatmap, float).sum(0)
    total = mass.sum()
    if not np.isfinite(total) or total <= 1e-12:
        return 0.0
    return float((mass * np.linspace(-1.0, 1.0, len(mass))).sum() / total)


class Perceive(ServiceBehaviour):
    """Observe, run the OOD-aware policy once, and publish what it saw.

    Detection is debounced downstream; this node counts: ``ood_streak`` (consecutive ticks above the band) and
    ``ok_streak`` (consecutive ticks within it). ``detection_bins`` is the per-bin majority over the last
    ``window`` OOD ticks — one tick's heatmap is noisy, the side chosen for a recovery should not be.
    ``heat_lean`` is where the heatmap's mass sits across the three cameras (its column centroid, −1 = far left,
    +1 = far right), averaged over the same ticks: clutter right of centre inside the middle camera lights no side bin
    but still leans right.
    ``heat_lean_middle`` is that centroid inside the middle camera alone (−1 its left edge, +1 its right): where
    trouble ahead sits, undisturbed by something hot in a side camera.
    ``view_still`` says whether the score and every bin's score are those of the previous tick (to 1e-6, relative):
    a blacked-out camera gives the same frame wherever the robot is, and so does a still scene to a standing robot.
    ``detection_onset`` says whether a sudden onset (`Perception.onset_flag`: the onset channel's jump of the score,
    or the change channel's appearance between two frames) flagged most of those ticks.
    During a recovery a tick whose goal check fails (`Perception.goal_unreachable`: a goal-conditioned policy's
    distance head puts the goal out of reach) counts as OOD too, so the recovery does not end there; outside one it
    counts only as the perception says (`Perception.ood`).
    They forget the OOD ticks after ``window`` in-distribution ones — except during a recovery, whose later options
    (a sidestep after a wait) still need to know where the detection was.

    With ``random_sides`` each detection (the first OOD tick after the bins were forgotten) draws a seeded coin
    (`Services.rng`): heads, left and right are swapped in ``detection_bins`` and the leans are negated until the next
    detection. The tree then picks its side blind to the heatmap, and decides everything else as it would: what is
    localised, whether the trouble is ahead, beside or everywhere, what was tried here, where the route bends.

    With ``heat_filter`` above 0 the bins and the leans come instead from the heatmap filtered per cell over every
    OOD tick of the detection and the recovery: an exponential filter, ``h ← f·h + (1 − f)·heatmap`` (``f`` is
    ``heat_filter``, the weight of the past), so one tick's stray activation on the other side does not turn the
    recovery round. The bins are the detector's own bin test (``policy.bins``) on the filtered map — for a policy
    without one, its bin scores filtered the same way, OOD above 1 — plus any bin the change channel holds this tick.
    0 keeps the window's majority.

    A perception that raises, or yields a non-finite image or score, is a fault: the robot is stopped, the reason
    is kept in ``services.fault`` and this node fails, so the tree fails and the runner asks for help with that
    reason. No action from a faulty perception ever reaches the robot.

    Args:
        window: OOD ticks the bin majority is taken over (and the in-distribution ticks that forget them).
        heat_filter: the heatmap filter's weight of the past per OOD tick (0: off, the window's majority).
        random_sides: swap left and right at random per detection (the matched blind tree).
    """

    INPUT_PORTS = {"recovering": PortInformation(bool, description="from InDistribution: keep the detection's bins "
                                                 "through the recovery, and count the goal check", default_value=False)}
    OUTPUT_PORTS = {
        "perception": PortInformation(Perception, description="the policy's Perception this tick"),
        "pose": PortInformation(np.ndarray, description="odometry pose (x, y, yaw)"),
        "ood_streak": PortInformation(int, description="consecutive ticks with score above the band", default_value=0),
        "ok_streak": PortInformation(int, description="consecutive ticks within the band", default_value=0),
        "detection_bins": PortInformation(tuple, description="(left, middle, right): bin OOD in most recent OOD ticks",
                                          default_value=(False, False, False)),
        "heat_lean": PortInformation(float, description="heatmap centroid over the recent OOD ticks (-1 left .. +1 right)",
                                     default_value=0.0),
        "heat_lean_middle": PortInformation(float, description="the same inside the middle camera only", default_value=0.0),
        "detection_onset": PortInformation(bool, description="the onset or the change channel flagged most recent OOD ticks",
                                           default_value=False),
        "view_still": PortInformation(bool, description="the score and every bin's score as at the previous tick (a dead "
                                      "camera's frame, or a still scene from a standing robot)", default_value=False),
    }
    DEFAULT_KEYS = {"perception": "/perception", "pose": "/pose", "ood_streak": "/ood_streak",
                    "ok_streak": "/ok_streak", "detection_bins": "/detection_bins",
                    "heat_lean": "/heat_lean", "heat_lean_middle": "/heat_lean_middle",
                    "detection_onset": "/detection_onset", "view_still": "/view_still", "recovering": "/recovering"}
    STATUSES = "SUCCESS every tick; FAILURE on a perception fault (robot stopped, reason in services.fault)"
    EVERY_TICK = True  # the tree's eyes: a composite with memory above it would skip it (validate warns)

    def __init__(self, name: str, services: Services, window: Annotated[int, tunable("n_consecutive")],
                 heat_filter: Annotated[float, tunable("heat_filter")] = 0.0,
                 random_sides: Annotated[bool, tunable("random_sides")] = False, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if window < 1:
            raise ValueError("window must be at least 1")
        self.window = window
        self.heat_filter = heat_filter
        self.random_sides = random_sides
        self._swap = False  # this detection's coin (random_sides)
        self._heat: np.ndarray | None = None  # the filtered heatmap (heat_filter > 0)
        self._scores: np.ndarray | None = None  # the filtered bin scores, for a policy without a bin test
        self._bins: deque[np.ndarray] = deque(maxlen=window)
        self._lean: deque[float] = deque(maxlen=window)
        self._lean_mid: deque[float] = deque(maxlen=window)
        self._onset: deque[bool] = deque(maxlen=window)
        self._previous: np.ndarray | None = None  # last tick's score and bin scores, for view_still
        self._request: StepRequest | None = None  # this tick's step, observed in `tick` when batched

    def tick(self) -> Iterator[py_trees.behaviour.Behaviour]:  # and a StepRequest, when batched
        """With ``services.batched``, observe first and yield the step as a `StepRequest` for whoever batches
        steps, then tick as usual (`update` reads the served request)."""
        if self.services.batched:
            self._request = self._observe()
            if self._request.error is None:
                yield self._request  # type: ignore[misc]  # passed on by every composite, taken by the runner
        yield from super().tick()

    def _observe(self) -> StepRequest:
        """This tick's observation, in a request for the policy's step (its ``error`` set when observing failed)."""
        svc = self.services
        req = StepRequest(svc.policy)
        try:
            obs = svc.robot.observe()
            svc.now = float(obs.t)
            svc.observation = obs
            if obs.images.dtype.kind == "f" and not np.isfinite(obs.images).all():
                raise FloatingPointError("non-finite camera image")
            req.observation = obs
        except Exception as e:  # noqa: BLE001 - reported as a perception fault by update
            req.error = e
        return req

    def update(self) -> Status:
        svc = self.services
        req, self._request = self._request or self._observe(), None
        try:
            if req.error is not None:
                raise req.error
            obs = req.observation
            assert obs is not None
            if req.perception is None:  # not served by a batch: step here
                t0 = time.perf_counter()
                req.perception = svc.policy.step(obs)
                req.seconds = time.perf_counter() - t0
            p: Perception = req.perception
            svc.step_s += req.seconds
            svc.steps += 1
            if not (np.isfinite(p.score) and np.isfinite(p.action).all()):
                raise FloatingPointError(f"non-finite policy output (score {p.score}, action {p.action})")
        except Exception as e:  # noqa: BLE001 - any perception fault must stop the robot, never crash the run
            svc.fault = f"perception fault: {type(e).__name__}: {e}"
            svc.robot.stop()
            self.feedback_message = svc.fault
            return Status.FAILURE
        ood_streak = self.last("ood_streak", 0)
        ok_streak = self.last("ok_streak", 0)
        # a recovery does not end while the goal check puts the goal out of reach (a goal-conditioned policy), though
        # that check alone does not start one: only the detector detects (unless the mission's goal_check is detect)
        recovering = bool(self.read("recovering", False))
        if p.ood or (p.goal_unreachable and recovering):
            ood_streak, ok_streak = ood_streak + 1, 0
            if self.random_sides and not self._bins:  # a new detection: its coin
                self._swap = bool(svc.rng.random() < 0.5)
            self._bins.append(np.asarray(p.bin_ood, bool))
            self._lean.append(heat_centroid(p.heatmap))
            self._lean_mid.append(self._middle_lean(p.heatmap))
            self._onset.append(p.onset_flag)
            if self.heat_filter > 0:
                self._filter(p)
        else:
            ood_streak, ok_streak = 0, ok_streak + 1
            if ok_streak >= self.window and not recovering:
                self._bins.clear()
                self._lean.clear()
                self._lean_mid.clear()
                self._onset.clear()
                self._heat, self._scores = None, None
        votes = np.sum(self._bins, axis=0) * 2 > len(self._bins) if self._bins else np.zeros(3, bool)
        lean = float(np.mean(self._lean)) if self._lean else 0.0
        lean_mid = float(np.mean(self._lean_mid)) if self._lean_mid else 0.0
        if self.heat_filter > 0 and self._heat is not None:
            votes, lean, lean_mid = self._filtered_bins(p), heat_centroid(self._heat), self._middle_lean(self._heat)
        if self.random_sides and self._swap:  # blind: the coin put the trouble on the other side
            votes, lean, lean_mid = np.asarray(votes)[::-1], -lean, -lean_mid
        self._set_output("perception", p)
        self._set_output("pose", np.asarray(obs.pose, float))
        self._set_output("ood_streak", ood_streak)
        self._set_output("ok_streak", ok_streak)
        self._set_output("detection_bins", tuple(bool(b) for b in votes))
        self._set_output("heat_lean", lean)
        self._set_output("heat_lean_middle", lean_mid)
        self._set_output("detection_onset", bool(sum(self._onset) * 2 > len(self._onset)))
        values = np.array([p.score, *np.asarray(p.bin_scores, float)], float)
        still = self._previous is not None and bool(np.allclose(values, self._previous, rtol=1e-6, atol=0.0))
        self._previous = values
        self._set_output("view_still", still)
        self.feedback_message = p.describe()
        return Status.SUCCESS


    @staticmethod
    def _middle_lean(heatmap: np.ndarray) -> float:
        w = heatmap.shape[1] // 3
        return heat_centroid(heatmap[:, w : 2 * w])

    def _filter(self, p: Perception) -> None:
        f = self.heat_filter
        heat = np.asarray(p.heatmap, np.float32)
        scores = np.asarray(p.bin_scores, float)
        if self._heat is None or self._scores is None or self._heat.shape != heat.shape:
            self._heat, self._scores = heat.copy(), scores.copy()
        else:
            self._heat = f * self._heat + (1.0 - f) * heat
            self._scores = f * self._scores + (1.0 - f) * scores

    def _filtered_bins(self, p: Perception) -> np.ndarray:
        bins = getattr(self.services.policy, "bins", None)
        if bins is not None and hasattr(bins, "classify"):
            ood = np.asarray(bins.classify(self._heat)[1], bool)
        else:
            ood = np.asarray(self._scores) > 1.0
        if p.change_held:  # the change channel's own bins (held by its own hold, not by the score's bins)
            ood = ood | (np.asarray(p.bin_ood, bool) & ~(np.asarray(p.bin_scores) > 1.0))
        return ood
