"""The expert demonstrator: pure pursuit on the path centreline, reacting to pedestrians at a distance.

What the expert reacts to is what the VIB keeps (see the foundation issue): it slows in proportion to how close a
pedestrian in front is (using where the pedestrian will be, not only where it is), waits for one crossing, and
swerves within the path away from one beside it. It does *not* react to static clutter — there is none on a
nominal path — so a blocked path is new to the policy. It never sees a failure.

`DartNoise` perturbs the executed action (temporally correlated noise) while the clean expert action is the
label, so demonstrations contain returns to the path (DART, Laskey et al. 2017).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .route import PATH_HALF_WIDTH, Route


@dataclass(frozen=True)
class ExpertConfig:
    """Expert tuning. Distances are centre to centre (m), speeds m/s."""

    v_nominal: float = 0.8
    lookahead_m: float = 1.2
    omega_max: float = 1.5
    slow_m: float = 4.0  # start slowing for a pedestrian in front this close
    stop_m: float = 2.3  # stand still when one is this close
    lane_m: float = 2.2  # |lateral| within which a pedestrian is "in the way"
    watch_m: float = 3.0  # |lateral| within which a passing one still slows the robot (to half speed)
    predict_s: float = 0.8  # also react to where a walker will be this soon
    swerve_m: float = 0.25  # stay within the painted path


class Expert:
    """Computes the clean expert action from the robot pose and pedestrian states (privileged information)."""

    def __init__(self, route: Route, config: ExpertConfig | None = None):
        self.route = route
        self.cfg = config or ExpertConfig()
        self.idx: int | None = None
        self.offset = 0.0

    def reset(self) -> None:
        self.idx = None
        self.offset = 0.0

    def act(self, pose: np.ndarray, pedestrians: list[tuple[np.ndarray, np.ndarray]], dt: float = 0.1) -> tuple[float, float]:
        """Return ``(v, omega)`` for ``pose`` given ``(position, velocity)`` of each visible pedestrian."""
        cfg = self.cfg
        self.idx, s, lateral = self.route.project(pose[:2], self.idx)
        c, sn = np.cos(pose[2]), np.sin(pose[2])
        factor, swerve = 1.0, 0.0
        for pos, vel in pedestrians:
            for q in (pos, pos + vel * cfg.predict_s):
                rel = q - pose[:2]
                x, y = rel @ np.array([c, sn]), rel @ np.array([-sn, c])
                if x < -0.3 or abs(y) > cfg.watch_m:
                    continue
                d = float(np.hypot(x, y))
                f = float(np.clip((d - cfg.stop_m) / (cfg.slow_m - cfg.stop_m), 0.0, 1.0))
                if abs(y) > cfg.lane_m:
                    f = max(f, 0.5)
                factor = min(factor, f)
            _, _, ped_lat = self.route.project(pos, self.idx, window=40)
            if abs(ped_lat - lateral) < 4.0 and np.linalg.norm(pos - pose[:2]) < 6.0:
                swerve = -np.sign(ped_lat - lateral + 1e-9) * cfg.swerve_m
        self.offset += float(np.clip(swerve - self.offset, -0.3 * dt, 0.3 * dt))
        self.offset = float(np.clip(self.offset, -PATH_HALF_WIDTH + 0.1, PATH_HALF_WIDTH - 0.1))

        tx, ty, _ = self.route.pose_at(s + cfg.lookahead_m, self.offset)
        rel = np.array([tx, ty]) - pose[:2]
        xt, yt = rel @ np.array([c, sn]), rel @ np.array([-sn, c])
        if xt <= 0.05:  # target behind or beside: turn toward it first
            return 0.0, float(np.sign(yt + 1e-9) * cfg.omega_max * 0.6)
        gamma = 2.0 * yt / (xt * xt + yt * yt)
        v = cfg.v_nominal * factor / (1.0 + 0.8 * abs(gamma))
        omega = max(v, 0.4) * gamma  # keep steering authority when slow
        if abs(omega) > cfg.omega_max:
            v *= cfg.omega_max / abs(omega)
            omega = float(np.sign(omega) * cfg.omega_max)
        if factor == 0.0:  # waiting: still align with the path
            omega = float(np.clip(1.5 * np.arctan2(yt, xt), -cfg.omega_max, cfg.omega_max)) * 0.3
        return float(v), float(omega)


class DartNoise:
    """Ornstein-Uhlenbeck perturbation of the executed action (the label stays clean)."""

    def __init__(self, rng: np.random.Generator, sigma_v: float = 0.08, sigma_omega: float = 0.2, tau_s: float = 0.7):
        self.rng = rng
        self.sigma = np.array([sigma_v, sigma_omega])
        self.tau = tau_s
        self.state = np.zeros(2)

    def __call__(self, action: tuple[float, float], v_nominal: float = 0.8, dt: float = 0.1) -> tuple[float, float]:
        """Perturb ``action``; speed noise scales with the expert's speed so waiting stays waiting."""
        a = np.exp(-dt / self.tau)
        self.state = a * self.state + np.sqrt(1 - a * a) * self.sigma * self.rng.standard_normal(2)
        scale = float(np.clip(action[0] / v_nominal, 0.0, 1.0))
        return float(action[0] + scale * self.state[0]), float(action[1] + self.state[1])
