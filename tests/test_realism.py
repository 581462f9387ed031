"""The realism models' statistics, each seeded: what a robot with a real robot's flaws reports, and what the executive
makes of it."""

import math

import numpy as np
import pytest

from infer_bt.mission.route_tracking import RouteTracker
from infer_bt.sim.flawed_robot import CameraFlaws, FlawedRobot, Localiser, Odometry, planned_route
from infer_bt.sim.realism import (
    CameraModel,
    LocalisationModel,
    OdometryModel,
    PedestrianModel,
    RealismSpec,
    RouteKnowledge,
    realism,
)
from infer_bt.sim.robot import SimRobot
from infer_bt.sim.spec import FailureSpec

from .conftest import world_spec


def _straight(n_m: float, step_m: float = 0.1):
    """True poses of a drive straight along +x, ``step_m`` a period."""
    return [np.array([k * step_m, 0.0, 0.0]) for k in range(int(n_m / step_m) + 1)]


# --- presets ------------------------------------------------------------------------------------------------------
def test_a_preset_fills_every_part_and_a_mission_sets_fields_over_it():
    r = realism("realistic", odometry={"scale_error": 0.03})
    assert r.odometry.scale_error == 0.03 and r.odometry.yaw_bias_deg_per_m == 0.05  # the rest stays the preset's
    assert r.camera.latency_periods == 1 and r.route.every_m == 5.0 and r.pedestrians.approach
    assert not r.ideal and realism().ideal and RealismSpec().ideal
    assert realism("ideal", camera={"read_noise": 1.0}).camera.read_noise == 1.0
    assert not realism("ideal", camera={"read_noise": 1.0}).ideal


def test_a_field_nothing_implements_is_refused():
    with pytest.raises(ValueError):
        realism("realistic", camera={"rolling_shutter": True})
    with pytest.raises(ValueError):
        realism("superb")


# --- odometry -----------------------------------------------------------------------------------------------------
def test_odometry_drift_over_100_m_falls_within_the_configured_band():
    m = OdometryModel(scale_error=0.02, yaw_bias_deg_per_m=0.0, noise_m_per_sqrt_m=0.01)
    errors = []
    for seed in range(40):
        odo = Odometry(m, np.zeros(3), np.random.default_rng(seed))
        for p in _straight(100.0):
            pose = odo.update(p)
        errors.append(float(np.hypot(*pose[:2])) - 100.0)
    errors = np.abs(errors)
    # scale error in ±2 m, plus a random walk of 1 cm/√m: σ 0.1 m over 100 m
    assert errors.max() <= 2.0 + 4 * 0.1
    assert errors.max() > 1.0  # the drift is there: some runs draw a scale error near the bound
    assert len(set(np.round(errors, 6))) == 40  # each seed draws its own


def test_heading_bias_grows_with_distance_within_its_band():
    m = OdometryModel(yaw_bias_deg_per_m=0.05, yaw_noise_deg_per_sqrt_m=0.1)
    out = []
    for seed in range(40):
        odo = Odometry(m, np.zeros(3), np.random.default_rng(seed))
        for p in _straight(100.0):
            pose = odo.update(p)
        out.append(abs(math.degrees(pose[2])))
    # ±0.05 °/m over 100 m is ±5°, the random walk 0.1 °/√m adds σ 1°
    assert max(out) <= 5.0 + 4 * 1.0 and max(out) > 2.5


def test_odometry_without_flaws_is_the_truth():
    odo = Odometry(OdometryModel(), np.zeros(3), np.random.default_rng(0))
    for p in _straight(10.0):
        pose = odo.update(p)
    assert np.allclose(pose, [10.0, 0.0, 0.0])


# --- cameras ------------------------------------------------------------------------------------------------------
def _flat(level: float) -> np.ndarray:
    return np.full((3, 48, 64, 3), level, np.uint8)


def test_read_and_shot_noise_have_the_configured_variance():
    cam = CameraFlaws(CameraModel(read_noise=4.0, shot_noise=0.5), 50.0, np.random.default_rng(0))
    for level in (20.0, 100.0, 200.0):
        out = cam(_flat(level), 0.0, 0.0).astype(float)
        assert out.var() == pytest.approx(16.0 + 0.5 * level, rel=0.08)
        assert out.mean() == pytest.approx(level, abs=0.2)


def test_gain_wander_is_stationary_with_the_configured_spread():
    cam = CameraFlaws(CameraModel(gain_drift=0.1, gain_tau_s=1.0), 50.0, np.random.default_rng(1))
    gains = []
    for _ in range(3000):
        gains.append(cam(_flat(100.0), 0.0, 0.0)[:, 0, 0, 0].astype(float) / 100.0)
    log_gain = np.log(np.array(gains)[200:])
    assert log_gain.std() == pytest.approx(0.1, rel=0.2)


@pytest.mark.parametrize("periods", [0, 1, 2])
def test_frame_latency_delays_a_change_by_the_configured_periods(periods):
    cam = CameraFlaws(CameraModel(latency_periods=periods), 50.0, np.random.default_rng(0))
    seen = [cam(_flat(0.0 if k < 5 else 200.0), 0.0, 0.0)[0, 0, 0, 0] for k in range(10)]
    assert seen.index(200) == 5 + periods


def test_dropped_frames_repeat_the_one_before_at_the_configured_rate():
    cam = CameraFlaws(CameraModel(drop_rate=0.2), 50.0, np.random.default_rng(0))
    repeats = 0
    for k in range(1, 2001):
        out = cam(_flat(k % 250), 0.0, 0.0)
        repeats += int((out[:, 0, 0, 0] != k % 250).sum())
    assert repeats / (3 * 2000) == pytest.approx(0.2, abs=0.02)


def test_motion_blur_grows_with_the_yaw_rate():
    rng = np.random.default_rng(0)
    img = (rng.random((3, 48, 64, 3)) * 255).astype(np.uint8)
    cam = CameraFlaws(CameraModel(exposure_s=0.02), 50.0, np.random.default_rng(0))

    def roughness(omega):
        return float(np.abs(np.diff(cam(img, 0.0, omega).astype(float), axis=2)).mean())

    assert roughness(0.0) == pytest.approx(float(np.abs(np.diff(img.astype(float), axis=2)).mean()))
    assert roughness(1.0) < 0.8 * roughness(0.0) and roughness(3.0) < roughness(1.0)


# --- actuation ----------------------------------------------------------------------------------------------------
def test_actuation_lag_and_dead_time_delay_the_response():
    spec = realism("ideal", actuation={"lag_s": 0.3, "dead_periods": 2})
    r = FlawedRobot(world_spec(length=40.0), seed=0, render=False, pedestrians=False, realism=spec)
    ideal = SimRobot(world_spec(length=40.0), seed=0, render=False, pedestrians=False)
    vs, vi = [], []
    for _ in range(20):
        r.command(0.5, 0.0)
        ideal.command(0.5, 0.0)
        vs.append(r.state.v)
        vi.append(ideal.state.v)
    assert vs[0] == vs[1] == 0.0 and vs[2] > 0.0  # two periods of dead time
    # a first-order lag of 0.3 s: 63 % of the step 0.3 s after it starts to act (the accel limit is not reached)
    assert vs[2 + 3 - 1] == pytest.approx(0.5 * (1 - math.exp(-1.0)), rel=0.05)
    assert vi[3] == pytest.approx(0.5)  # the ideal base is at speed by then


def test_a_stop_brakes_through_the_base_instead_of_halting():
    r = FlawedRobot(world_spec(length=40.0), seed=0, render=False, pedestrians=False,
                    realism=realism("ideal", actuation={"lag_s": 0.2}))
    for _ in range(30):
        r.command(0.8, 0.0)
    r.stop()
    assert 0.0 < r.state.v < 0.8
    for _ in range(40):
        r.stop()
    assert r.state.v == 0.0 and r.state.omega == 0.0


# --- localisation -------------------------------------------------------------------------------------------------
def test_the_localiser_is_bounded_and_jumps_at_the_configured_rate():
    m = LocalisationModel(enabled=True, error_m=0.2, yaw_error_deg=2.0, jumps_per_min=6.0, jump_m=2.0, jump_s=1.0)
    loc = Localiser(m, np.random.default_rng(0))
    errs = np.array([np.hypot(*loc.estimate(np.zeros(3))[:2]) for _ in range(36_000)])  # an hour
    jumps = int(((errs[1:] > 1.2) & (errs[:-1] <= 1.2)).sum())
    assert jumps == pytest.approx(6.0 * 60, rel=0.15)
    off = errs[errs <= 1.2]
    assert off.max() <= 3 * 0.2 * math.sqrt(2) + 1e-9 and off.std() > 0.05


# --- pedestrians --------------------------------------------------------------------------------------------------
def _close_walker(model, seed=0, failure=None):
    f = failure or FailureSpec(type="dynamic_obstacle", at_m=6.0, side="left", linger_s=3.0)
    r = SimRobot(world_spec("plaza", length=40.0), seed=seed, failures=[f], render=False, pedestrians=False,
                 pedestrian_model=model)
    while not r.failures.events:
        r.command(0.6, 0.0)
    return r, next(p for p in r.crowd.pedestrians if p.kind == "close")


def test_the_close_pedestrian_walks_in_from_out_of_view_and_stops():
    r, p = _close_walker(PedestrianModel(approach=True))
    rel = p.pos - r.pose[:2]
    bearing = abs(math.degrees(math.remainder(math.atan2(rel[1], rel[0]) - r.pose[2], math.tau)))
    assert bearing > r.rig.fov_deg / 2  # starts outside the cameras' view
    target = p.waypoints[0].copy()
    steps = []
    for _ in range(45):  # 3.5 m at 1.3 m/s, and into its 3 s linger
        before = p.pos.copy()
        r.stop()
        steps.append(float(np.hypot(*(p.pos - before))))
    assert max(steps) == pytest.approx(1.3 * 0.1, rel=1e-6)  # at its walking speed
    assert np.allclose(p.pos, target) and steps[-1] == 0.0  # then it stands where it stepped in


def test_the_linger_is_drawn_around_the_failures_and_some_stay():
    lingers, stays = [], 0
    for seed in range(60):
        _, p = _close_walker(PedestrianModel(linger_spread=0.5, stay_p=0.3), seed=seed)
        lingers.append(p.linger_s)
        stays += int(np.isfinite(p.stay_until_s))
    assert np.median(lingers) == pytest.approx(3.0, rel=0.2) and np.std(np.log(lingers)) == pytest.approx(0.5, rel=0.3)
    assert 8 <= stays <= 30


def test_one_who_stays_stands_until_the_robot_has_gone_round():
    r, p = _close_walker(PedestrianModel(stay_p=1.0))
    start = p.pos.copy()
    for _ in range(200):  # 20 s: far past its 3 s linger
        r.stop()
    assert np.allclose(p.pos, start)
    r.s = p.stay_until_s + 0.1  # the robot has passed it
    for _ in range(10):
        r.crowd.update(0.1, r.pose[:2], r.s)
    assert not np.allclose(p.pos, start)


def test_a_nominal_walker_ahead_stops_in_the_path():
    spec = world_spec("plaza", length=200.0, peds=30.0)
    base = SimRobot(spec, seed=3, render=False)
    stopping = SimRobot(spec, seed=3, render=False, pedestrian_model=PedestrianModel(nominal_stop_p=1.0))
    ahead = [p for p in stopping.crowd.pedestrians if p.kind == "ahead" and len(p.waypoints) >= 3]
    assert ahead and all(3.0 <= p.linger_s <= 8.0 and p.linger_at > 0 for p in ahead)
    assert all(p.linger_s == 0.0 for p in base.crowd.pedestrians)  # the ideal world's walkers never stop


# --- route knowledge and tracking ---------------------------------------------------------------------------------
def test_the_planned_route_is_coarse_and_off_by_the_maps_error():
    world = SimRobot(world_spec("park", length=200.0), seed=1, render=False).world
    pts, at = planned_route(world.route, RouteKnowledge(every_m=5.0, offset_m=0.3, offset_span_m=20.0), seed=1)
    assert at[0] == 0.0 and at[-1] == pytest.approx(world.route.length) and len(at) == len(pts)
    assert np.allclose(np.hypot(*np.diff(pts, axis=0)[:-1].T), 5.0, atol=0.5)
    offsets = np.array([world.route.project(p)[2] for p in pts])
    assert offsets[0] == pytest.approx(0.0, abs=1e-6) and 0.15 < np.sqrt(np.mean(offsets**2)) < 0.5
    # smooth: waypoints 5 m apart are correlated by exp(-5/20) = 0.78
    assert np.corrcoef(offsets[1:], offsets[:-1])[0, 1] > 0.5
    assert planned_route(world.route, RouteKnowledge(), seed=1) is None


def _l_route():
    leg1 = np.stack([np.linspace(0, 40, 161), np.zeros(161)], 1)
    leg2 = np.stack([np.full(160, 40.0), np.linspace(0.25, 40, 160)], 1)
    return np.concatenate([leg1, leg2])


def test_the_tracker_takes_the_drift_out_across_the_route_and_at_a_bend():
    route = _l_route()
    odo = Odometry(OdometryModel(scale_error=0.03, yaw_bias_deg_per_m=0.3), np.zeros(3), np.random.default_rng(2))
    tracker = RouteTracker(route[::4], scale_bound=0.02)
    truth = [np.array([x, y, 0.0 if k < 160 else math.pi / 2]) for k, (x, y) in enumerate(route)]
    worst_odo = worst_tracked = 0.0
    for k, p in enumerate(truth):
        pose = odo.update(p)
        tracker.update(pose, None, following=True, dt=0.1)
        if k == 150:  # 37.5 m straight: nothing fixes the distance along it, so it is known within 2 % of it
            assert tracker.along_m == pytest.approx(0.02 * 37.5 * odo.scale, rel=0.02)
        if k == 210:  # 12.5 m past the bend, which fixed it
            assert tracker.along_m <= 0.5 + 0.02 * 12.5 * odo.scale
        if k > 200:  # past the bend
            worst_odo = max(worst_odo, float(np.hypot(*(pose[:2] - p[:2]))))
            worst_tracked = max(worst_tracked, float(np.hypot(*(tracker.to_map(pose)[:2] - p[:2]))))
    assert worst_odo > 3.0 and worst_tracked < 1.0 and tracker.fits > 10


def test_the_tracker_follows_a_localiser_and_ignores_its_brief_jumps():
    tracker = RouteTracker(_l_route()[::4])
    odo = np.array([10.0, 0.5, 0.1])  # odometry off the truth (10, 0, 0) by 0.5 m and 0.1 rad
    for _ in range(100):
        tracker.update(odo, np.array([10.0, 0.0, 0.0]), following=False, dt=0.1)
    assert np.allclose(tracker.to_map(odo), [10.0, 0.0, 0.0], atol=1e-3)
    for _ in range(20):  # a 2 s jump of 2 m
        tracker.update(odo, np.array([12.0, 0.0, 0.0]), following=False, dt=0.1)
    assert np.allclose(tracker.to_map(odo), [10.0, 0.0, 0.0], atol=1e-3)
    for _ in range(40):  # one that lasts: the localiser was right
        tracker.update(odo, np.array([12.0, 0.0, 0.0]), following=False, dt=0.1)
    assert np.allclose(tracker.to_map(odo)[:2], [12.0, 0.0], atol=0.05)


# --- the flawed robot as a whole ----------------------------------------------------------------------------------
def test_the_same_seed_gives_the_same_flawed_run():
    def run(seed):
        r = FlawedRobot(world_spec(length=30.0, peds=10.0), seed=seed, realism=realism("realistic"))
        frames = []
        for k in range(30):
            frames.append(r.observe())
            r.command(0.6, 0.2 * math.sin(k / 5))
        return frames

    a, b, c = run(5), run(5), run(6)
    assert all(np.array_equal(x.images, y.images) and np.array_equal(x.pose, y.pose) for x, y in zip(a, b))
    assert not all(np.array_equal(x.images, y.images) for x, y in zip(a, c))


def test_the_executive_gets_odometry_and_the_evaluation_keeps_the_truth():
    r = FlawedRobot(world_spec(length=40.0), seed=0, render=False, pedestrians=False,
                    realism=realism("ideal", odometry={"scale_error": 0.05}))
    for _ in range(100):
        r.command(0.8, 0.0)
    obs = r.observe()
    assert not np.allclose(obs.pose, r.pose) and obs.map_pose is None
    assert abs(np.hypot(*(obs.pose[:2] - r.world.route.pose_at(0.0)[:2])) / r.distance_m - 1.0) <= 0.05 + 1e-6


def test_the_tracker_is_not_dragged_off_when_the_robot_leaves_the_path():
    route = _l_route()
    tracker = RouteTracker(route[::4])
    for k in range(400):  # exact odometry; the robot drifts 4 m off the route's first leg while "following"
        x = 0.1 * k
        y = 0.0 if x < 10 else min((x - 10) * 0.2, 4.0)
        tracker.update(np.array([x, y, 0.0]), None, following=True, dt=0.1)
    assert np.allclose(tracker.to_map(np.array([x, y, 0.0]))[:2], [x, y], atol=1.0)  # not 4 m


@pytest.mark.parametrize("localiser", [False, True])
def test_a_mission_under_realism_drives_on_odometry_and_keeps_the_truth_for_its_summary(localiser):
    from infer_bt.mission.runner import MissionRunner
    from infer_bt.mission.schema import load_mission

    m = load_mission("campus_corridor")
    flaws = realism("realistic", odometry={"scale_error": 0.05, "yaw_bias_deg_per_m": 0.5},
                    localisation={"enabled": localiser})
    m = m.model_copy(update={"realism": flaws, "failures": [], "legs": [m.legs[0].model_copy(update={"end_m": 40.0})]})
    runner = MissionRunner(m)
    assert isinstance(runner.robot, FlawedRobot) and runner.tracker is not None and m.aligned()
    rec = runner.run().as_dict()
    assert rec["outcome"] == "completed", rec["reason"]
    r = rec["realism"]
    assert r["preset"] == "realistic" and r["odometry_error_m"] > 1.0
    # a localiser bounds the error; without one the distance along a straight stays odometry's (5 % here)
    assert r["tracked_error_m"] < (0.6 if localiser else 0.6 * r["odometry_error_m"])
    # the track is the truth (evaluation); the executive's pose was the drifting odometry
    assert np.allclose(rec["track"]["pose"][-1][:2], runner.robot.pose[:2], atol=1e-3)
    assert not np.allclose(runner.robot.odometry.pose[:2], runner.robot.pose[:2], atol=0.3)


def test_the_ideal_preset_builds_the_simulator_itself():
    from infer_bt.mission.runner import MissionRunner
    from infer_bt.mission.schema import load_mission

    m = load_mission("nf2_dead_end")
    runner = MissionRunner(m)
    assert type(runner.robot) is SimRobot and runner.tracker is None and not m.aligned()
    assert runner.route is runner.robot.world.route
