"""Preview images: what the cameras see at a point of the route, and where that is on the map."""

from __future__ import annotations

import cv2
import numpy as np

from .robot import SimRobot
from .topdown import draw_map

UPSCALE = 4
LABEL = (255, 255, 255)


def _label(img: np.ndarray, text: str, org: tuple[int, int]) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, LABEL, 1, cv2.LINE_AA)


def camera_strip(images: np.ndarray, scale: int = UPSCALE) -> np.ndarray:
    """The camera images side by side (BGR), upscaled with nearest neighbour, labelled (one camera: ``camera``)."""
    strip = np.concatenate(list(images), axis=1)[..., ::-1]
    strip = cv2.resize(strip, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    w = images.shape[2] * scale
    for i, name in enumerate(("left", "middle", "right") if len(images) == 3 else ("camera",)):
        cv2.line(strip, (i * w, 0), (i * w, strip.shape[0]), (0, 0, 0), 1)
        _label(strip, name, (i * w + 6, 18))
    return np.ascontiguousarray(strip)


def preview_image(mission, seed: int, at_m: float = 0.0) -> np.ndarray:
    """Cameras at route distance ``at_m`` above a 20 m local map and a whole-route overview (BGR)."""
    robot = SimRobot(mission.world, seed=seed, failures=mission.failures, start_s=at_m)
    obs = robot.observe()
    strip = camera_strip(obs.images)
    half = strip.shape[1] // 2
    peds = [p.pos for p in robot.crowd.visible]
    local = draw_map(robot.world, robot.pose[:2], 10.0, half, robot.pose, peds)
    route = robot.world.route
    lo, hi = route.pts.min(0) - 12, route.pts.max(0) + 12
    overview = draw_map(robot.world, (lo + hi) / 2, float(max(hi - lo)) / 2, half, robot.pose, peds)
    _label(local, f"local 20 m, s = {at_m:.0f} m", (8, 20))
    _label(overview, f"{mission.name}: {route.length:.0f} m, style {mission.world.style}", (8, 20))
    return np.concatenate([strip, np.concatenate([local, overview], axis=1)], axis=0)


def run_map(robot: SimRobot, trajectory: np.ndarray | None) -> np.ndarray:
    """The whole route with the driven trajectory, the final pose and any collision (BGR)."""
    route = robot.world.route
    lo, hi = route.pts.min(0) - 12, route.pts.max(0) + 12
    markers = [(np.array(robot.collision.xy), (0, 0, 255))] if robot.collision else []
    img = draw_map(robot.world, (lo + hi) / 2, float(max(hi - lo)) / 2, 900, robot.pose, trajectory=trajectory, markers=markers)
    return img


def png_bytes(image: np.ndarray) -> bytes:
    """A BGR image as PNG bytes."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("the image could not be encoded as PNG")
    return buf.tobytes()
