"""The compiled renderer draws the numpy reference's images and depth byte for byte."""

import numpy as np
import pytest

from infer_bt.sim.render import CameraRig, Dynamic, Renderer
from infer_bt.sim.render_compiled import CompiledRenderer
from infer_bt.sim.renderers import make_renderer
from infer_bt.sim.spec import SegmentSpec, WorldSpec
from infer_bt.sim.style import STYLES
from infer_bt.sim.world import build_world


def frames(world, rng, n):
    """Poses along and off the route (to ±0.5 m, ±30°), a third of them with pedestrians close by."""
    for i in range(n):
        x, y, yaw = world.route.pose_at(rng.uniform(0, world.route.length))
        pose = np.array([x + rng.normal(0, 0.5), y + rng.normal(0, 0.5), yaw + rng.normal(0, 0.5)])
        dyn = None
        if i % 3 == 0:
            k = int(rng.integers(1, 4))
            dyn = Dynamic(pose[:2] + rng.uniform(-3, 3, (k, 2)), np.full(k, 0.25), np.tile([0.0, 1.7], (k, 1)),
                          rng.uniform(0, 255, (k, 3, 3)).astype(np.float32), np.tile([0.8, 1.4], (k, 1)))
        yield pose, dyn


@pytest.mark.parametrize("style", sorted(STYLES))
@pytest.mark.parametrize("kind", ["corridor", "plaza", "park"])
def test_the_same_bytes_as_the_numpy_renderer(kind, style):
    world = build_world(WorldSpec(style=style, segments=[SegmentSpec(kind=kind, length_m=40, pedestrians_per_100m=10)]), 7)
    rng = np.random.default_rng([7, len(kind), len(style)])
    for rig, n in ((CameraRig(), 20), (CameraRig(width=96, height=72), 5)):
        ref, fast = Renderer(world, rig), CompiledRenderer(world, rig)
        for pose, dyn in frames(world, rng, n):
            (img_a, dep_a), (img_b, dep_b) = ref.render_with_depth(pose, dyn), fast.render_with_depth(pose, dyn)
            assert img_a.dtype == img_b.dtype == np.uint8 and img_a.shape == img_b.shape
            assert img_a.tobytes() == img_b.tobytes() and dep_a.tobytes() == dep_b.tobytes()


def test_robots_draw_with_the_compiled_renderer_unless_told_otherwise():
    from infer_bt.sim.robot import SimRobot

    spec = WorldSpec(segments=[SegmentSpec(kind="corridor", length_m=20)])
    a, b = SimRobot(spec, seed=1), SimRobot(spec, seed=1, renderer="numpy")
    assert isinstance(a.renderer, CompiledRenderer) and type(b.renderer) is Renderer
    assert a.observe().images.tobytes() == b.observe().images.tobytes()
    with pytest.raises(ValueError, match="renderer"):
        make_renderer(a.world, None, "opengl")
