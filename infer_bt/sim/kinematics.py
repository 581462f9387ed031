"""Unicycle kinematics with velocity and acceleration limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..robot import Limits  # noqa: F401 - the platform limits live with the Robot interface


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
