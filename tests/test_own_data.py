"""Your own data: bags (ROS 1, ROS 2 sqlite3, MCAP) and GNM folders both ways, routes from a recorded drive, a
foreign policy behind the detectors, and the detectors' figures on recorded data."""

import json
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from infer_bt.data.bag_export import write_bag
from infer_bt.data.bag_import import BagTopics, import_bag, odometry_actions
from infer_bt.data.collect import collect, record_episode
from infer_bt.data.episodes import iter_episodes, read_manifest, write_manifest
from infer_bt.data.gnm_format import export_gnm, import_gnm, read_traj_data
from infer_bt.sim.kinematics import integrate
from infer_bt.sim.render import CameraRig

RIG = CameraRig(width=32, height=24)


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """Two simulated drives at 64×48 with depth labels (the recording), and the folder they are in."""
    root = tmp_path_factory.mktemp("drives") / "sim"
    collect(root, episodes=2, seed=0, steps=30, rig=CameraRig(), length_m=20.0, depth=True)
    return root, list(iter_episodes(root))


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3", "mcap"])
def test_a_bag_gives_back_the_episodes_it_was_written_from(tmp_path, drives, fmt):
    _, eps = drives
    bag = tmp_path / ("drive.bag" if fmt == "ros1" else "drive")
    topics = write_bag(eps, bag, fmt)
    report = import_bag(bag, tmp_path / "small", topics, RIG)  # resized to a 32×24 rig
    got = list(iter_episodes(tmp_path / "small"))
    assert [len(g) for g in got] == [len(e) for e in eps] and report.episodes == 2
    assert len(report.gaps) == 1 and set(report.gaps[0]["topics"]) == {*topics.cameras, *topics.depth, "/odom",
                                                                           "/cmd_vel"}  # the second between drives
    for e, g in zip(eps, got):
        resized = np.stack([[cv2.resize(c, (32, 24), interpolation=cv2.INTER_AREA) for c in f] for f in e.images])
        assert np.array_equal(g.images, resized)
        assert np.abs(g.pose - e.pose).max() < 1e-6 and g.pose.dtype == np.float64
        assert np.array_equal(g.executed, e.executed)  # the recorded commands
        assert np.allclose(np.diff(g.t), 0.1) and g.expert is None and g.s is None
        assert np.allclose(g.progress()[-1], np.hypot(*np.diff(e.pose[:, :2], axis=0).T).sum(), atol=1e-4)
    import_bag(bag, tmp_path / "full", BagTopics(topics.cameras, topics.odom, topics.cmd, topics.depth), CameraRig())
    for e, g in zip(eps, iter_episodes(tmp_path / "full")):
        assert np.array_equal(g.images, e.images) and np.array_equal(g.inv_depth, e.inv_depth)


def test_actions_from_odometry_invert_the_unicycle_exactly_and_follow_the_simulator(tmp_path, drives):
    rng = np.random.default_rng(3)
    v, w = rng.uniform(-0.5, 1.2, 50), rng.uniform(-1.4, 1.4, 50)
    poses = [np.array([1.0, -2.0, 3.0])]
    for a, b in zip(v, w):
        poses.append(integrate(poses[-1], a, b, 0.1))
    got = odometry_actions(np.array(poses), np.arange(51) * 0.1)
    assert np.abs(got - np.column_stack([v, w])).max() < 1e-9
    _, eps = drives
    topics = write_bag(eps, tmp_path / "b", "mcap")
    import_bag(tmp_path / "b", tmp_path / "odo", BagTopics(topics.cameras, topics.odom), RIG)
    got = list(iter_episodes(tmp_path / "odo"))
    assert [len(g) for g in got] == [len(e) - 1 for e in eps]  # each drive's last frame has no next pose
    for g, e in zip(got, eps):
        # the commands are what the base was told, the odometry what it did: the same once it has accelerated
        # from rest (its first 0.4 s), to the float32 the episodes store
        err = np.abs(g.executed - e.executed[: len(g)])
        assert err[5:].max() < 1e-5 and (g.executed[:3, 0] < e.executed[:3, 0]).all()


def _one_camera_bag(path, skip=(), jitter=0.0, ticks=30):
    """A hand-written ROS 2 bag: one camera at 10 Hz (less the ticks in ``skip``), odometry at 20 Hz."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types

    def header(t):
        sec, ns = divmod(int(round(t * 1e9)), 10**9)
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns), frame_id="f")

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cam = w.add_connection("/cam", "sensor_msgs/msg/Image", typestore=store)
        odom = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        for k in range(2 * ticks):
            t = 50.0 + k * 0.05
            pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.05 * k, y=0.0, z=0.0),
                                               orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
            z = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
            msg = T["nav_msgs/msg/Odometry"](
                header=header(t), child_frame_id="b",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](linear=z, angular=z),
                                                                 covariance=np.zeros(36)))
            w.write(odom, int(t * 1e9), store.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
            if k % 2 == 0 and k // 2 not in skip:
                tc = t + (jitter if k % 4 == 0 else -jitter)
                img = np.full((24, 32, 3), k, np.uint8)
                w.write(cam, int(tc * 1e9), store.serialize_cdr(T["sensor_msgs/msg/Image"](
                    header=header(tc), height=24, width=32, encoding="rgb8", is_bigendian=0, step=96,
                    data=img.reshape(-1)), "sensor_msgs/msg/Image"))


def test_gaps_and_dropped_frames_are_reported_never_filled(tmp_path):
    _one_camera_bag(tmp_path / "b", skip={12}, jitter=0.02)
    rig = CameraRig(width=32, height=24, cameras=1, fov_deg=90.0)
    report = import_bag(tmp_path / "b", tmp_path / "d", BagTopics(("/cam",), "/odom"), rig)
    assert [(g["ticks"], g["topics"]) for g in report.gaps] == [(1, ["/cam"])]
    assert report.gaps[0]["start_s"] == pytest.approx(51.22)  # the grid starts at the last first message (50.02)
    assert report.dropped["/cam"] == [pytest.approx(51.3 - 0.02)]
    eps = list(iter_episodes(tmp_path / "d"))
    # before and after the gap, each less its last frame (no next pose); the grid ends at the last camera frame
    assert [len(e) for e in eps] == [11, 15]
    assert [int(e.images[0, 0, 0, 0, 0]) for e in eps] == [0, 26]  # the frames as recorded: none repeated
    assert np.allclose(eps[0].executed, [[1.0, 0.0]] * 11)  # 5 cm per 0.05 s of odometry
    tight = import_bag(tmp_path / "b", tmp_path / "tight", BagTopics(("/cam",), "/odom"), rig, tolerance_s=0.01)
    # a camera 0.02 s off the grid, and the odometry too (its stamps fall on 0.05 s), are beyond 0.01 s
    assert tight.episodes == 0 and len(tight.gaps) == 1 and tight.gaps[0]["ticks"] == 29
    assert tight.gaps[0]["topics"] == ["/cam", "/odom"]


def test_an_interrupted_import_resumes_with_only_what_is_missing(tmp_path, drives):
    _, eps = drives
    topics = write_bag(eps, tmp_path / "b", "sqlite3")
    import_bag(tmp_path / "b", tmp_path / "d", topics, RIG)
    manifest = read_manifest(tmp_path / "d")
    whole = json.dumps(manifest["episodes"])
    last = manifest["episodes"].pop()
    (tmp_path / "d" / last["file"]).unlink()
    manifest["import"]["complete"] = False
    write_manifest(tmp_path / "d", manifest)  # as an import stopped before its last episode leaves it
    again = import_bag(tmp_path / "b", tmp_path / "d", topics, RIG)
    assert again.written == 1 and json.dumps(read_manifest(tmp_path / "d")["episodes"]) == whole
    with pytest.raises(ValueError, match="different dataset"):
        import_bag(tmp_path / "b", tmp_path / "d", topics, CameraRig(width=16, height=12))


def test_bad_bags_and_topics_are_one_line_naming_them(tmp_path, drives, run_cli):
    _, eps = drives
    write_bag(eps[:1], tmp_path / "b", "mcap")
    code, _, err = run_cli("import-bag", tmp_path / "b", "--out", tmp_path / "o", "--cameras", "/nope")
    assert code == 2 and "no topic '/nope'" in err and "/camera/middle/image_raw" in err and len(err.splitlines()) == 1
    code, _, err = run_cli("import-bag", tmp_path / "b", "--out", tmp_path / "o", "--cameras", "/odom")
    assert code == 2 and "nav_msgs/msg/Odometry, not sensor_msgs" in err
    assert not (tmp_path / "o" / "manifest.json").exists()  # nothing written for a refused import
    (tmp_path / "junk.bag").write_bytes(b"not a bag")
    code, _, err = run_cli("import-bag", tmp_path / "junk.bag", "--out", tmp_path / "o", "--cameras", "/a")
    assert code == 2 and "not a readable ROS 1 or ROS 2 bag" in err
    code, _, err = run_cli("import-bag", tmp_path / "b", "--out", tmp_path / "o", "--cameras", "/a,/b")
    assert code == 2 and "three cameras or one" in err


def test_calibrating_on_an_imported_bag_gives_the_band_of_the_episodes(tmp_path, tiny_trained):
    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.calibration_config import CalibrationConfig

    topics = write_bag(iter_episodes(tiny_trained.calib), tmp_path / "cal_bag", "mcap")
    import_bag(tmp_path / "cal_bag", tmp_path / "imported", topics, RIG, split="calibration")
    cfg = CalibrationConfig(detector="patch", alpha=0.4, T=20, debounce=1)
    direct = calibrate(tiny_trained.model, tiny_trained.calib, cfg)
    imported = calibrate(tiny_trained.model, tmp_path / "imported", cfg)
    for name in direct.detectors:
        a, b = direct.detectors[name].alarm.band, imported.detectors[name].alarm.band
        assert np.allclose(a.mu, b.mu, atol=1e-6) and a.width == pytest.approx(b.width, abs=1e-6)


def test_a_gnm_folder_imports_and_exports_losslessly_but_for_jpeg(tmp_path, drives):
    _, eps = drives
    src = tmp_path / "gnm"
    for k, e in enumerate(eps):
        (src / f"run_{k}").mkdir(parents=True)
        for i, img in enumerate(e.images[:, 1]):
            cv2.imwrite(str(src / f"run_{k}" / f"{i}.jpg"), img[..., ::-1])
        with open(src / f"run_{k}" / "traj_data.pkl", "wb") as f:
            pickle.dump({"position": e.pose[:, :2].astype(np.float64) * 1.1, "yaw": e.pose[:, 2].astype(np.float64)}, f)
    one = CameraRig(cameras=1, fov_deg=90.0)
    import_gnm(src, tmp_path / "eps", one, hz=5.0)
    export_gnm(tmp_path / "eps", tmp_path / "back")
    for k in range(2):
        a, b = read_traj_data(src / f"run_{k}" / "traj_data.pkl"), read_traj_data(tmp_path / "back" / f"run_{k}" / "traj_data.pkl")
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])  # bit for bit
        x = cv2.imread(str(src / f"run_{k}" / "3.jpg")).astype(int)
        y = cv2.imread(str(tmp_path / "back" / f"run_{k}" / "3.jpg")).astype(int)
        assert np.abs(x - y).mean() < 3.0  # one more JPEG encoding
    first = list(iter_episodes(tmp_path / "eps"))
    assert first[0].images.shape[1] == 1 and np.allclose(np.diff(first[0].t), 0.2)
    assert np.allclose(first[0].executed[-1], 0) and first[0].meta["last_action"] == "stop"
    import_gnm(tmp_path / "back", tmp_path / "eps2", one, hz=5.0)
    for a, b in zip(first, iter_episodes(tmp_path / "eps2")):
        assert np.array_equal(a.pose, b.pose) and np.array_equal(a.executed, b.executed)


def test_a_gnm_pickle_that_would_run_code_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("ran",))

    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "traj_data.pkl").write_bytes(pickle.dumps({"position": Evil(), "yaw": []}))
    with pytest.raises(ValueError, match="not an array"):
        read_traj_data(tmp_path / "t" / "traj_data.pkl")


MISSION = """name: recorded_route
seed: 4
tree: infer
policy: gnm
realism: {{preset: ideal}}
world:
  style: campus
  segments:
    - {{kind: corridor, length_m: 60, turns: 2}}
legs:
  - {{name: indoor, end_m: {end}, time_budget_s: 120, goal_every_m: 2.0}}
route: {route}
"""


def test_a_mission_follows_a_route_made_from_a_recorded_drive(tmp_path, run_cli):
    from infer_bt.mission.schema import load_mission

    (tmp_path / "m0.yaml").write_text(MISSION.format(end=40, route="none.yaml").replace("route: none.yaml\n", ""))
    mission = load_mission(tmp_path / "m0.yaml")
    drive = record_episode(mission.world, mission.seed, 700, CameraRig(), dart=False)  # the expert drives it once
    write_bag([drive], tmp_path / "drive", "mcap")
    code, out, err = run_cli("make-route", tmp_path / "drive", "--out", tmp_path / "route", "--every", "2",
                             "--cameras", "/camera/left/image_raw,/camera/middle/image_raw,/camera/right/image_raw")
    assert code == 0, err
    views = (tmp_path / "route" / "views" / "views.csv").read_text().splitlines()
    assert views[0] == "s_m,x_m,y_m,yaw_rad,left,middle,right" and len(views) > 15
    (tmp_path / "m.yaml").write_text(MISSION.format(end=45, route="route/route.yaml"))
    assert run_cli("validate", tmp_path / "m.yaml")[0] == 0
    code, out, err = run_cli("run", tmp_path / "m.yaml", "--json", tmp_path / "run.json", "--quiet")
    assert code == 0, err
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["outcome"] == "completed" and run["distance_m"] > 40
    table = tmp_path / "route" / "views" / "views.csv"
    rows = table.read_text().splitlines()
    x = rows[5].split(",")
    rows[5] = ",".join([x[0], str(float(x[1]) + 5.0), *x[2:]])  # a view's pose 5 m off the route
    table.write_text("\n".join(rows) + "\n")
    code, _, err = run_cli("validate", tmp_path / "m.yaml")
    assert code == 2 and "views.csv" in err and "view 4" in err


def test_goal_views_off_their_route_are_bad_input_naming_the_view(tmp_path):
    from infer_bt.mission.route_file import check_goal_view_poses, read_route_file
    from infer_bt.specfile import SpecError

    (tmp_path / "r.yaml").write_text("waypoints: [[0, 0], [10, 0]]\n")
    route = read_route_file(tmp_path / "r.yaml")
    check_goal_view_poses(route, np.array([2.0, 4.0]), np.array([[2.0, 0.1, 0.0], [4.0, -0.2, 0.0]]), tmp_path)
    with pytest.raises(SpecError, match="view 1"):
        check_goal_view_poses(route, np.array([2.0, 4.0]), np.array([[2.0, 0.1, 0.0], [4.0, 5.0, 0.0]]), tmp_path)


def test_one_camera_end_to_end_with_bins_from_the_image_columns(tmp_path):
    from infer_bt.mission.runner import MissionRunner
    from infer_bt.mission.schema import load_mission
    from infer_bt.policy.config import PolicyConfig, TrainConfig
    from infer_bt.policy.train import train
    from infer_bt.shipped import missions
    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.calibration_config import CalibrationConfig

    one = CameraRig(cameras=1, fov_deg=90.0)
    collect(tmp_path / "tr", episodes=3, seed=0, steps=60, rig=one)
    collect(tmp_path / "cal", episodes=12, seed=0, steps=40, rig=one, split="calibration", length_m=20.0)
    model, _ = train(tmp_path / "tr", PolicyConfig(latent=16, hidden=32, channels=(8, 16, 16)),
                     TrainConfig(epochs=1, batch=4, threads=1), seed=0)
    assert model.cfg.cameras == 1 and model.cfg.rig().cameras == 1
    result = calibrate(model, tmp_path / "cal", CalibrationConfig(detector="patch", alpha=0.3, T=20, debounce=1,
                                                                   onset_alpha=0.0, change_alpha=0.0))
    policy = result.policy(model)
    runner = MissionRunner(load_mission(missions()["nf2_local_minimum"]), policy=policy)
    run = runner.run()
    p = runner.perception()
    assert p.heatmap.shape == (48, 64) and runner.robot.observe().images.shape == (1, 48, 64, 3)
    acts = [e["detail"] for e in run.events if e["kind"] == "recovery_action"]
    assert run.outcome in ("completed", "help_requested") and acts  # the local minimum is seen, and acted on
    assert any(a in ("rotate_left", "rotate_right") for a in acts)  # a side: one bin of the image's columns
    # the home detector too: its proximity net (untrained here: the code path) reads the one camera
    import torch

    from infer_bt.ood.proximity import ProximityConfig, ProximityNet

    torch.manual_seed(0)
    net = ProximityNet(ProximityConfig(channels=(8, 16, 16)))
    fused = calibrate(model, tmp_path / "cal", CalibrationConfig(detector="proximity", alpha=0.3, T=20, debounce=1,
                                                                  onset_alpha=0.0, change_alpha=0.0), proximity=net)
    runner = MissionRunner(load_mission(missions()["nf2_local_minimum"]), policy=fused.policy(model))
    runner.run()
    assert runner.perception().heatmap.shape == (48, 64) and len(runner.perception().bin_ood) == 3


def test_a_foreign_policy_trained_on_imported_data_runs_nf2_through_the_tree(tmp_path):
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "docs" / "examples" / "foreign_policy.py"
    spec = importlib.util.spec_from_file_location("foreign_policy", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    run = example.main(tmp_path, episodes=4, steps=60, epochs=2)
    assert run.outcome in ("completed", "help_requested")
    assert any(e["kind"] == "ood_detected" for e in run.events)  # the patch Gaussians on its own layers fire
    assert (tmp_path / "band.json").exists() and (tmp_path / "patch.npz").exists()


def test_ood_report_gives_the_papers_figures_on_recorded_data(tmp_path, tiny_trained, run_cli):
    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.calibration_config import CalibrationConfig

    folder = tiny_trained.save(tmp_path / "m")
    calibrate(tiny_trained.model, tiny_trained.calib, CalibrationConfig(detector="patch", alpha=0.4, T=20,
                                                                        debounce=1)).write(folder)
    collect(tmp_path / "sim", episodes=2, seed=5, steps=160, rig=RIG, split="test", length_m=30.0)
    eps = list(iter_episodes(tmp_path / "sim"))
    for e in eps:
        e.images[100:115] = 0  # a camera failure from 10 s to 11.4 s of each drive
    write_bag(eps, tmp_path / "bag", "mcap", t0_s=1000.0)
    import_bag(tmp_path / "bag", tmp_path / "rec", BagTopics(("/camera/left/image_raw", "/camera/middle/image_raw",
                                                              "/camera/right/image_raw"), "/odom", "/cmd_vel"), RIG)
    starts = [e["start_s"] for e in read_manifest(tmp_path / "rec")["episodes"]]
    (tmp_path / "labels.csv").write_text("start_s,end_s,bins,episode\n" + "".join(
        f"{s + 10.0:.2f},{s + 11.4:.2f},all,\n" for s in starts) + "5000,5001,,\n")
    code, out, err = run_cli("ood-report", "--model", folder, "--data", tmp_path / "rec", "--labels",
                             tmp_path / "labels.csv", "--out", tmp_path / "report")
    assert code == 0, err
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["failures"] == 2 and report["normals"] >= 4 and report["unused_labels"] == [4]
    assert report["detectors"]["patch"]["detection_auc"] > 0.5 and "recognition_auc" in report["detectors"]["patch"]
    assert "detection AUC" in out
    (tmp_path / "bad.csv").write_text("1,abc\n")
    code, _, err = run_cli("ood-report", "--model", folder, "--data", tmp_path / "rec", "--labels",
                           tmp_path / "bad.csv", "--out", tmp_path / "r2")
    assert code == 2 and "bad.csv" in err and ":1" in err


def test_a_ros2_robot_has_three_cameras_or_one(tmp_path):
    from infer_bt.mission.schema import load_mission
    from infer_bt.specfile import SpecError

    base = "name: m\nworld: {segments: [{kind: corridor, length_m: 20}]}\nlegs: [{name: a, end_m: 10, time_budget_s: 30}]\n"
    (tmp_path / "one.yaml").write_text(base + "ros2: {cameras: [/camera/image_raw]}\n")
    assert load_mission(tmp_path / "one.yaml").ros2.cameras == ("/camera/image_raw",)
    (tmp_path / "two.yaml").write_text(base + "ros2: {cameras: [/a, /b]}\n")
    with pytest.raises(SpecError) as e:
        load_mission(tmp_path / "two.yaml")
    assert e.value.line == 4 and "three" in str(e.value)


def test_compressed_images_and_millimetre_depth_decode_as_the_robot_sent_them():
    from rosbags.typesys import Stores, get_typestore

    from infer_bt.ros_formats import depth_m, image_rgb

    T = get_typestore(Stores.ROS2_JAZZY).types
    rgb = np.random.default_rng(1).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    ok, png = cv2.imencode(".png", rgb[..., ::-1])
    msg = T["sensor_msgs/msg/CompressedImage"](header=T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="c"), format="png",
        data=np.frombuffer(png.tobytes(), np.uint8))
    assert ok and np.array_equal(image_rgb(msg), rgb)
    mm = np.array([[0, 500], [1250, 65535]], "<u2")
    depth = T["sensor_msgs/msg/Image"](header=msg.header, height=2, width=2, encoding="16UC1", is_bigendian=0, step=4,
                                       data=np.frombuffer(mm.tobytes(), np.uint8))
    assert np.allclose(depth_m(depth), [[np.inf, 0.5], [1.25, 65.535]])  # 0: no reading
