"""Benchmarks behind ``infer-bt bench``: they measure and report, never assert."""

from __future__ import annotations

import tempfile
import time

import numpy as np


def bench_sim(frames: int = 400) -> dict[str, float]:
    """Render rate (three cameras per frame) at two resolutions, and end-to-end collection throughput."""
    from .data.collect import collect
    from .mission.schema import builtin_mission
    from .sim.render import CameraRig, Renderer
    from .sim.world import build_world

    figures: dict[str, float] = {}
    spec = builtin_mission("campus").world
    t0 = time.perf_counter()
    for seed in range(5):
        world = build_world(spec, seed)
    figures["build_ms_300m"] = (time.perf_counter() - t0) / 5 * 1e3
    route = world.route
    poses = [route.pose_at(s) for s in np.linspace(0.0, route.length, frames)]
    for w, h in ((64, 48), (96, 72)):
        renderer = Renderer(world, CameraRig(width=w, height=h))
        renderer.render(poses[0])
        t0 = time.perf_counter()
        for p in poses:
            renderer.render(p)
        figures[f"render_fps_3x{w}x{h}"] = frames / (time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        manifest = collect(d, episodes=3, seed=0, steps=200)
        figures["collect_frames_per_s"] = manifest["counts"]["frames"] / (time.perf_counter() - t0)
    return figures
