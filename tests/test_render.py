"""Renderer: determinism, camera geometry, and what the images contain."""

import numpy as np
import pytest

from infer_bt.sim.render import CameraRig, Renderer
from infer_bt.sim.robot import SimRobot
from infer_bt.sim.world import Kind, build_world

from .conftest import world_spec

MARK = (255, 0, 255)  # a colour no style uses


def _marked_world(bearing_deg: float, dist: float = 4.0):
    world = build_world(world_spec("park", 30, clutter=0.0), 3)
    pose = world.route.pose_at(5.0)
    a = pose[2] + np.deg2rad(bearing_deg)
    c = pose[:2] + dist * np.array([np.cos(a), np.sin(a)])
    world.add_cylinders(c, 0.3, (0.0, 3.0), (MARK,) * 3, (1e6, 1e6), Kind.PILLAR)
    return world, pose


def _magenta(images):
    """Pixels of the marker's hue (shading and fog change its brightness, not that R and B dominate G)."""
    x = images.astype(int)
    return (x[..., 0] - x[..., 1] > 60) & (x[..., 2] - x[..., 1] > 60)


def _cameras_showing_mark(images):
    hit = _magenta(images)
    return [cam for cam in range(3) if hit[cam].any()]


@pytest.mark.parametrize("bearing,camera", [(50.0, 0), (-50.0, 2), (0.0, 1)])
def test_object_bearing_selects_camera(bearing, camera):
    world, pose = _marked_world(bearing)
    images = Renderer(world).render(pose)
    assert _cameras_showing_mark(images) == [camera]
    assert CameraRig().bearing_camera(np.deg2rad(bearing)) == camera


def test_left_object_is_left_of_right_object_within_a_camera():
    centres = {}
    for bearing in (10.0, -10.0):
        world, pose = _marked_world(bearing)
        img = Renderer(world).render(pose)[1]
        hit = _magenta(img).any(0)
        centres[bearing] = np.flatnonzero(hit).mean()
    # +10° (left of the heading) lands in the middle camera's left half, -10° in its right half
    assert centres[10.0] < 32 < centres[-10.0]


def test_same_seed_same_images_to_the_byte():
    spec = world_spec("plaza", 30, peds=20.0)
    a = SimRobot(spec, seed=7)
    b = SimRobot(spec, seed=7)
    c = SimRobot(spec, seed=8)
    for _ in range(15):
        a.command(0.6, 0.1)
        b.command(0.6, 0.1)
        c.command(0.6, 0.1)
    ia, ib, ic = a.observe().images, b.observe().images, c.observe().images
    assert ia.dtype == np.uint8 and ia.shape == (3, 48, 64, 3)
    assert ia.tobytes() == ib.tobytes()
    assert ia.tobytes() != ic.tobytes()


def test_resolution_is_configurable_and_images_are_not_flat():
    world = build_world(world_spec("corridor", 20), 0)
    img = Renderer(world, CameraRig(width=96, height=72)).render(world.route.pose_at(3.0))
    assert img.shape == (3, 72, 96, 3)
    # sky/walls above, floor and the painted path below: rich enough to learn from
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    path_colour = np.array(world.style.path)
    bottom_centre = img[1, -6:, 40:56].reshape(-1, 3).astype(int)
    assert np.abs(bottom_centre - path_colour).sum(1).min() < 60  # the path strip is under the robot


@pytest.mark.parametrize("dist", [2.0, 4.0])
def test_depth_of_an_object_straight_ahead_and_its_pooled_inverse(dist):
    from infer_bt.sim.render import SKY_DEPTH_M
    from infer_bt.sim.robot import pooled_inverse_depth

    world, pose = _marked_world(0.0, dist)
    r = Renderer(world)
    images, depth = r.render_with_depth(pose)
    np.testing.assert_array_equal(images, r.render(pose))  # the same image, depth beside it
    mark = _magenta(images)
    assert mark[1].any() and depth.shape == (3, 48, 64)
    # the pillar's front face is its radius (0.3 m) nearer than its centre
    assert np.median(depth[1][mark[1]]) == pytest.approx(dist - 0.3, abs=0.05)
    assert depth[1, 0].max() <= SKY_DEPTH_M + 1e-6 and depth[1, -1].min() < 3.0  # sky or far above, floor close below
    inv = pooled_inverse_depth(depth)
    assert inv.shape == (3, 6, 8) and inv.dtype == np.float16 and 0.0 <= inv.min() and inv.max() <= 2.0
    near = pooled_inverse_depth(np.full((3, 48, 64), 0.1, np.float32))
    assert np.all(near == 2.0)  # capped at 0.5 m
