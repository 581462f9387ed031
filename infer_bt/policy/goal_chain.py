"""`GoalChain`: a route given as goal views, GNM/ViNT style — a topological chain of images every few metres.

The goal-conditioned policy steers toward the chain's current view; the chain moves on to the next view when the
policy's distance head says the current one is near (``advance_m``), or that the next one is nearer than the
current one (the robot has passed it, e.g. after a recovery) — but not before the robot has travelled
``min_travel_m`` (odometry) since the last move: views a few metres apart in a plain corridor look alike, and a
distance head that reads two of them alike would otherwise run the chain ahead of the robot. A chain that has not
moved on while the robot went ``stall_m`` (straight-line odometry) from where it last did is stalled: the robot is
not getting to its goal (`stalled`). Numpy only: the chain is data the runner hands the policy, and tests script it
without a model.
"""

from __future__ import annotations

import numpy as np

STALL_SPACINGS = 4.0  # a chain is stalled after this many of its median spacings without moving on


class GoalChain:
    """Goal views ``[G, 3, H, W, 3]`` uint8 in route order, and where along the route each was taken (metres; None
    for views from elsewhere). ``min_travel_m`` None: half the chain's median spacing (0 without ``s``); ``stall_m``
    None: `STALL_SPACINGS` of them (never stalled without ``s``; 0 or inf: never)."""

    def __init__(self, images: np.ndarray, s: np.ndarray | None = None, advance_m: float = 1.0,
                 min_travel_m: float | None = None, stall_m: float | None = None):
        images = np.asarray(images)
        if images.ndim != 5 or len(images) == 0:
            raise ValueError(f"a goal chain needs views [G, 3, H, W, 3], not an array of shape {images.shape}")
        if advance_m <= 0:
            raise ValueError("advance_m must be positive")
        self.images = images
        self.s = None if s is None else np.asarray(s, float)
        gaps = np.diff(np.asarray(s, float)) if s is not None else np.zeros(0)
        if min_travel_m is None:
            min_travel_m = float(np.median(gaps)) / 2 if len(gaps) else 0.0
        if min_travel_m < 0:
            raise ValueError("min_travel_m must be at least 0")
        if stall_m is None:
            stall_m = STALL_SPACINGS * float(np.median(gaps)) if len(gaps) else 0.0
        if stall_m < 0:
            raise ValueError("stall_m must be at least 0")
        self.stall_m = float(stall_m) if 0 < stall_m < np.inf else None
        self.advance_m = float(advance_m)
        self.min_travel_m = float(min_travel_m)
        self.index = 0
        self.advances = 0
        self._since: np.ndarray | None = None  # where (x, y) the chain last moved on
        self._here: np.ndarray | None = None  # the odometry of the latest update

    def __len__(self) -> int:
        return len(self.images)

    @property
    def current(self) -> np.ndarray:
        return self.images[self.index]

    @property
    def next(self) -> np.ndarray | None:
        return self.images[self.index + 1] if self.index + 1 < len(self.images) else None

    @property
    def key(self) -> tuple[int, int]:
        """Which goal view is current: it changes when the chain moves on, and when `replace_rest` swaps the views."""
        return id(self.images), self.index

    @property
    def at_end(self) -> bool:
        return self.index == len(self.images) - 1

    @property
    def since_moved_m(self) -> float | None:
        """How far (straight line, odometry) the robot is from where the chain last moved on (the leg's first update
        before any move); None before an update with odometry."""
        if self._since is None or self._here is None:
            return None
        return float(np.hypot(*(self._here - self._since)))

    @property
    def stalled(self) -> bool:
        """The robot has gone ``stall_m`` from where the chain last moved on, and it has not moved on since."""
        d = self.since_moved_m
        return self.stall_m is not None and d is not None and d > self.stall_m

    def update(self, distance_m: float, next_distance_m: float | None = None, xy=None) -> bool:
        """Move on when the current goal is within ``advance_m`` or the next one reads nearer, and the robot (at
        odometry ``xy``; None: not checked) has come ``min_travel_m`` since the last move; returns whether it moved.
        The last view stays the goal."""
        if xy is not None:
            self._here = np.asarray(xy, float)[:2]
            if self._since is None:
                self._since = self._here
        if self.at_end:
            return False
        if xy is not None and self.advances and (self.since_moved_m or 0.0) < self.min_travel_m:
            return False
        near = distance_m <= self.advance_m
        passed = next_distance_m is not None and next_distance_m < distance_m
        if near or passed:
            self.index += 1
            self.advances += 1
            if xy is not None:
                self._since = self._here
            return True
        return False

    def replace_rest(self, image: np.ndarray) -> None:
        """From here on the goal is ``image`` alone (the simulator's infeasible goal: a view the robot cannot
        reach); the chain ends there."""
        self.images = np.concatenate([self.images[: self.index], np.asarray(image)[None]])
        if self.s is not None:
            self.s = np.append(self.s[: self.index], np.nan)
