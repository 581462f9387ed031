"""Unicycle kinematics with velocity and acceleration limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Limits:
    """Platform limits. Commands outside them are clamped, never passed through."""

    v_max: float = 1.0
    v_min: float = -0.5  # reversing (backtrack) is slower
    omega_max: float = 1.5
    accel: float = 1.5  # m/s^2
    alpha: float = 4.0  # rad/s^2

    def clamp(self, v: float, omega: float) -> tuple[float, float]:
        """Clamp a command to the velocity limits; non-finite values become 0."""
        v = float(v) if np.isfinite(v) else 0.0
        omega = float(omega) if np.isfinite(omega) else 0.0
        return float(np.clip(v, self.v_min, self.v_max)), float(np.clip(omega, -self.omega_max, self.omega_max))


@dataclass
class UnicycleState:
    pose: np.ndarray  # (x, y, yaw)
    v: float = 0.0
    omega: float = 0.0


def step_velocity(state: UnicycleState, v_cmd: float, omega_cmd: float, dt: float, limits: Limits) -> tuple[float, float]:
    """New (v, ω) after ``dt``: the command clamped to the limits and approached at the acceleration limits."""
    v_cmd, omega_cmd = limits.clamp(v_cmd, omega_cmd)
    dv = np.clip(v_cmd - state.v, -limits.accel * dt, limits.accel * dt)
    dw = np.clip(omega_cmd - state.omega, -limits.alpha * dt, limits.alpha * dt)
    return float(state.v + dv), float(state.omega + dw)


def integrate(pose: np.ndarray, v: float, omega: float, dt: float) -> np.ndarray:
    """Exact unicycle motion over ``dt`` at constant (v, ω)."""
    x, y, yaw = pose
    if abs(omega) < 1e-9:
        return np.array([x + v * dt * np.cos(yaw), y + v * dt * np.sin(yaw), yaw])
    yaw1 = yaw + omega * dt
    r = v / omega
    return np.array([x + r * (np.sin(yaw1) - np.sin(yaw)), y - r * (np.cos(yaw1) - np.cos(yaw)), _wrap(yaw1)])


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)
