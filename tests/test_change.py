"""The change channel: what the previous frame, shifted by the robot's motion, cannot explain."""

import math

import numpy as np
import pytest

from infer_bt.ood.alarm import Alarm
from infer_bt.ood.band import FunctionalBand
from infer_bt.ood.change import ChangeChannel, panorama, residual_reference
from infer_bt.ood.fast_path import camera_panorama, change_residual
from infer_bt.ood.perception import Perception
from infer_bt.sim.pedestrians import close_pedestrian
from infer_bt.sim.robot import SimRobot

from .conftest import world_spec


def _flat_band(bound: float, T: int = 20) -> FunctionalBand:
    return FunctionalBand(np.zeros(T), bound, np.ones(T), 0.2, 10, 10)  # 10 windows: a band at 0.2 can fire


def _textured(rng: np.random.Generator, h: int = 48, w: int = 64) -> np.ndarray:
    """Three cameras of smooth random texture (uint8), so small shifts change little."""
    base = rng.random((3, h // 4, w // 4, 3))
    return (np.kron(base, np.ones((1, 4, 4, 1))) * 255).astype(np.uint8)


@pytest.mark.parametrize("centre", [0, 3, -6])
def test_compiled_residual_equals_reference(centre):
    rng = np.random.default_rng(centre + 10)
    a = rng.random((24, 96, 3), dtype=np.float32)
    b = rng.random((24, 96, 3), dtype=np.float32)
    np.testing.assert_allclose(change_residual(a, b, 4, 2, 4, centre), residual_reference(a, b, 4, 2, 4, centre),
                               atol=1e-5)


def test_compiled_panorama_equals_reference():
    imgs = np.random.default_rng(1).integers(0, 256, (3, 48, 64, 3), dtype=np.uint8)
    np.testing.assert_allclose(camera_panorama(imgs, 2), panorama(imgs, 2), atol=1e-6)
    assert panorama(imgs, 2).shape == (24, 96, 3)


def test_a_small_shift_is_explained_and_an_appearance_is_not():
    rng = np.random.default_rng(0)
    frame = _textured(rng)
    pano = panorama(frame, 2)
    shifted = np.ascontiguousarray(np.roll(pano, 3, axis=1))  # the world slid 3 px right
    res = change_residual(pano, shifted, 4, 2, 4, 0)
    assert res[:, 1:-1].max() < 1e-6  # every inner cell found its match
    pasted = shifted.copy()
    pasted[8:20, 70:78] = [0.9, 0.1, 0.1]  # something red, 8 px wide, in the right camera
    res = change_residual(pano, pasted, 4, 2, 4, 0)
    assert res[:, 1:-1].max() > 0.5
    assert np.unravel_index(res.argmax(), res.shape)[1] in (17, 18, 19)


def test_yaw_compensation_explains_a_turn():
    rng = np.random.default_rng(2)
    pano = panorama(_textured(rng), 2)
    turned = np.ascontiguousarray(np.roll(pano, 9, axis=1))  # more than the ±4 px searched
    ch = ChangeChannel(focal_px=30.0)
    assert ch.centre(None) == 0
    ch._prev_yaw = 0.0
    assert ch.centre(9 / 30.0) == 9 and ch.centre(9 / 30.0 + 2 * math.pi) == 9  # wrapped
    assert change_residual(pano, turned, 4, 2, 4, 0)[:, 3:-3].max() > 0.05  # not found without the yaw
    assert change_residual(pano, turned, 4, 2, 4, 9)[:, 3:-3].max() < 1e-6


def test_hold_bins_and_reset():
    rng = np.random.default_rng(3)
    frame = _textured(rng)
    ch = ChangeChannel(hold=3, band=_flat_band(0.3))
    first = ch.update(0, frame)
    assert first.score == 0.0 and not first.held  # no previous frame after a reset
    assert not ch.update(1, frame).held  # nothing changed
    hit = frame.copy()
    hit[2, 10:40, 20:30] = (250, 20, 20)  # appears in the right camera
    r = ch.update(2, hit)
    assert r.held and r.score > 0.3 and r.bins == (False, False, True)
    assert [ch.update(t, hit).held for t in range(3, 6)] == [True, True, False]  # held 3 ticks in all, then clear
    ch.update(6, hit)
    ch.reset()
    assert ch.update(0, frame).score == 0.0


def test_alarm_flags_while_held_and_perception_calls_it_an_onset():
    rng = np.random.default_rng(4)
    frame = _textured(rng)
    alarm = Alarm(_flat_band(100.0), change=ChangeChannel(hold=2, band=_flat_band(0.3)))
    assert not alarm.update(0, 1.0, images=frame).ood
    hit = frame.copy()
    hit[0, 10:40, 30:40] = (20, 250, 20)
    r = alarm.update(1, 1.0, images=hit)
    assert r.ood and r.change is not None and r.change.bins == (True, False, False)
    assert alarm.update(2, 1.0, images=hit).ood and not alarm.update(3, 1.0, images=hit).ood
    assert not alarm.update(4, 1.0).ood  # no images: the channel is not run
    p = Perception((0.0, 0.0), 0.0, 1.0, 100.0, True, np.zeros((6, 24)), np.zeros(3), np.array([True, False, False]),
                   "left", 1, change=0.9, change_bound=0.3, change_held=True)
    assert p.onset_flag and "change 0.90 > 0.30 (held)" in p.describe()
    d = alarm.to_dict()
    back = Alarm.from_dict(d)
    assert back.change is not None and back.change.hold == 2 and back.change.band.bound(0) == pytest.approx(0.3)
    assert Alarm.from_dict({**d, "change": None}).change is None  # folders calibrated before the channel


def test_a_pedestrian_stepping_in_beside_the_robot_fires_the_shipped_channel():
    """The shipped calibration: a close pedestrian appearing 1.1 m away at 50° in a side camera (legs only, the
    case the score misses) passes the bound on its side; driving on without it does not."""
    from infer_bt.ood.policy import shared_policy

    change = shared_policy("default").alarm.change
    assert change is not None and change.band is not None
    for side in ("left", "right"):
        ch = ChangeChannel.from_dict(change.to_dict())
        robot = SimRobot(world_spec("park", peds=0.0, clutter=0.0), seed=5, pedestrians=False)
        readings = []
        for t in range(12):
            obs = robot.observe()
            readings.append(ch.update(t, obs.images, float(obs.pose[2])))
            if t == 8:
                robot.crowd.add(close_pedestrian(robot.state.pose, side, 1.1, 50.0, 3.0, robot.world.style,
                                                 np.random.default_rng(0)))
            robot.command(0.6, 0.0)
        assert not any(r.held for r in readings[:9])
        assert readings[9].held and readings[9].score > readings[9].bound
        assert readings[9].bins == ((True, False, False) if side == "left" else (False, False, True))


def test_one_odd_cell_is_not_an_appearance():
    """The score is the mean of the top_k cells: one changed cell (a walker's stride) scores a fifth of an area."""
    ch = ChangeChannel(top_k=5)
    res = np.zeros((6, 24), np.float32)
    res[2, 3] = 1.0
    assert ch.score(res) == pytest.approx(0.2)
    res[1:4, 3:5] = 1.0  # six cells
    assert ch.score(res) == pytest.approx(1.0)
    assert ChangeChannel.from_dict(ch.to_dict()).top_k == 5


def test_calibrate_fits_the_channel_and_a_run_steps_it_as_calibrated(tiny_trained, tmp_path):
    from infer_bt.data.episodes import iter_episodes
    from infer_bt.ood.policy import OODAwarePolicy
    from infer_bt.robot import Observation
    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.calibration_config import CalibrationConfig

    model, calib = tiny_trained.model, tiny_trained.calib
    cfg = CalibrationConfig(detector="patch", alpha=0.4, T=20, change_alpha=0.2, change_hold=4, debounce=1, onset_alpha=0.4)
    result = calibrate(model, calib, cfg)
    cal = result.band_json()
    assert cal["change"]["hold"] == 4 and cal["change"]["band"]["width"] is not None
    assert cal["detectors"]["vib_kl"]["change"] is None  # the paper's chain, as published
    assert 0.0 <= result.report["change_false_alarm_rate"] <= result.report["detector_false_alarm_rate"] <= 1.0
    result.write(tiny_trained.save(tmp_path / "m"))
    policy = OODAwarePolicy.load(tmp_path / "m")
    assert policy.alarm.change is not None and OODAwarePolicy.load(tmp_path / "m", "vib_kl").alarm.change is None
    assert OODAwarePolicy.load(tmp_path / "m", "mahalanobis").alarm.change is not None  # inherits the folder's
    ep = next(iter(iter_episodes(calib)))
    policy.reset()
    stepped = [policy.step(Observation(images=ep.images[i], pose=ep.pose[i].astype(float), t=0.0)).change
               for i in range(10)]
    np.testing.assert_allclose(stepped, policy.alarm.change.series(ep.images[:10], ep.pose[:10, 2]), rtol=1e-6)
    off = calibrate(model, calib, CalibrationConfig(detector="patch", alpha=0.4, T=20, change_alpha=0.0, debounce=1))
    assert off.band_json()["change"] is None and "change_false_alarm_rate" not in off.report


def test_the_change_band_is_fitted_on_the_rollouts_when_given(tiny_trained, tmp_path):
    """``change_data``: the channel's band comes from those episodes (the policy's rollouts), the other bands and
    the held-out rates from the calibration set; band.json names both datasets."""
    from infer_bt.data.collect import collect
    from infer_bt.sim.render import CameraRig
    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.calibration_config import CalibrationConfig

    other = tmp_path / "other"  # a differently seeded set stands in for rollouts: what matters is where the band comes from
    collect(other, episodes=6, seed=7, steps=40, rig=CameraRig(width=32, height=24), length_m=20.0, split="calibration")
    cfg = CalibrationConfig(detector="patch", alpha=0.4, T=20, change_alpha=0.2, change_hold=4, debounce=1,
                            detectors=("patch",))
    plain = calibrate(tiny_trained.model, tiny_trained.calib, cfg)
    on_other = calibrate(tiny_trained.model, tiny_trained.calib, cfg, change_data=other)
    a, b = plain.band_json(), on_other.band_json()
    assert a["band"] == b["band"] and a["bins"] == b["bins"]  # only the change channel moves
    assert a["change"]["band"] != b["change"]["band"]
    assert b["data"]["change_digest"] and "change_digest" not in a["data"]
    assert 0.0 <= on_other.report["change_rollout_false_alarm_rate"] <= 1.0
    assert "change_rollout_false_alarm_rate" not in plain.report
