"""The ROS 2 robot on a loopback DDS graph: it reads three cameras and odometry, publishes commands and the help
request, reports its sensors' ages (the runner's watchdog names a silent one), and a second process reaches it."""

import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("cyclonedds")

from infer_bt.mission.realtime import SensorWatchdog  # noqa: E402
from infer_bt.ros2 import messages as m  # noqa: E402
from infer_bt.ros2.dds import Node  # noqa: E402
from infer_bt.ros2.robot import Ros2Topics, ros2_robot  # noqa: E402

DOMAIN = 100 + os.getpid() % 100  # a domain of its own: parallel runs never see each other


@pytest.fixture
def graph():
    """The robot's side of a graph: publishers for its sensors, readers of what the executive sends."""
    node = Node(DOMAIN)
    topics = Ros2Topics(scan="/scan")
    pubs = {t: node.publisher(t, m.Image, reliable=False) for t in topics.cameras}
    pubs[topics.odom] = node.publisher(topics.odom, m.Odometry, reliable=False)
    pubs[topics.scan] = node.publisher(topics.scan, m.LaserScan, reliable=False)
    subs = {t: node.subscription(t, tp, reliable=True, depth=50)
            for t, tp in ((topics.cmd_vel, m.Twist), (topics.help, m.String))}
    return topics, pubs, subs


def publish(topics, pubs, t_s, cameras=None):
    for i, topic in enumerate(cameras or topics.cameras):
        pubs[topic].write(m.image_msg(np.full((24, 32, 3), 40 * (i + 1), np.uint8), t_s, topic))
    pubs[topics.odom].write(m.odometry_msg(np.array([1.0, 2.0, 0.5]), 0.2, 0.0, t_s))


def until(check, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = check()
        if got:
            return got
        time.sleep(0.01)
    return None


def test_the_robot_reads_its_sensors_and_sends_commands_and_help(graph):
    topics, pubs, subs = graph
    robot = ros2_robot(topics, node=Node(DOMAIN), image_size=(12, 16), first_wait_s=5.0)
    until(lambda: (publish(topics, pubs, 3.25), robot.sensor_ages()["odometry /odom"] < 0.2)[1])
    obs = robot.observe()
    assert obs.images.shape == (3, 12, 16, 3) and obs.images[1, 0, 0, 0] == 80  # resized to the policy's size
    assert obs.pose == pytest.approx([1.0, 2.0, 0.5]) and obs.t == pytest.approx(3.25)
    robot.command(0.3, -0.2)
    got = until(lambda: subs[topics.cmd_vel].take(N=10))
    assert (got[-1].linear.x, got[-1].angular.z) == (0.3, -0.2)
    robot.request_help("OOD persists")
    assert until(lambda: subs[topics.help].take(N=10))[-1].data == "OOD persists"
    pubs[topics.scan].write(m.LaserScan(m.Header(), -1.0, 1.0, 1.0, 0.0, 0.1, 0.1, 10.0, [0.5, 20.0, 3.0], []))
    scan = until(lambda: robot.ranges())
    assert scan.ranges.tolist() == [0.5, float("inf"), 3.0] and scan.bearings.tolist() == [-1.0, 0.0, 1.0]


def test_a_silent_camera_is_named_by_the_watchdog(graph):
    topics, pubs, _ = graph
    robot = ros2_robot(topics, node=Node(DOMAIN), first_wait_s=5.0)
    until(lambda: (publish(topics, pubs, 1.0), robot.sensor_ages()["odometry /odom"] < 0.2)[1])
    end = time.monotonic() + 0.8
    while time.monotonic() < end:  # the left camera falls silent; the others go on
        publish(topics, pubs, 1.0, cameras=topics.cameras[1:])
        time.sleep(0.05)
    reason = SensorWatchdog(0.5).check(robot)
    assert reason is not None and re.fullmatch(rf"camera {topics.cameras[0]} silent for \d+\.\d s", reason)
    assert set(robot.sensor_ages()) == {f"camera {t}" for t in topics.cameras} | {"odometry /odom"}


def test_a_twist_from_another_process_arrives_on_loopback():
    node = Node(DOMAIN + 1)
    sub = node.subscription("/cmd_vel", m.Twist, reliable=True, depth=50)
    code = ("import time; from infer_bt.ros2.dds import Node; from infer_bt.ros2.messages import Twist, twist_msg\n"
            f"w = Node({DOMAIN + 1}).publisher('/cmd_vel', Twist)\n"
            "for i in range(60):\n    w.write(twist_msg(0.5, i / 10)); time.sleep(0.05)\n")
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        got = until(lambda: sub.take(N=50), timeout=10.0)
    finally:
        proc.wait(timeout=10)
    assert got and got[0].linear.x == 0.5


def test_compressed_camera_topics_are_decoded():
    import cv2

    node = Node(DOMAIN + 3)
    topics = Ros2Topics(compressed=True)
    pubs = {t: node.publisher(t, m.CompressedImage, reliable=False) for t in topics.cameras}
    odom = node.publisher(topics.odom, m.Odometry, reliable=False)
    listener = node.subscription(topics.cmd_vel, m.Twist, reliable=True)  # the robot's side hears commands
    rgb = np.random.default_rng(1).integers(0, 256, (6, 8, 3), dtype=np.uint8)
    png = cv2.imencode(".png", rgb[..., ::-1])[1].tobytes()
    robot = ros2_robot(topics, node=Node(DOMAIN + 3), first_wait_s=5.0)

    def send():
        for t in topics.cameras:
            pubs[t].write(m.CompressedImage(m.Header(m.stamp(1.0), "cam"), "png", png))
        odom.write(m.odometry_msg(np.zeros(3), 0.0, 0.0, 1.0))
        return robot.sensor_ages()["odometry /odom"] < 0.2

    until(send)
    assert (robot.observe().images[2] == rgb).all() and listener is not None  # PNG is lossless


def test_a_mission_names_its_ros2_robot(tmp_path, run_cli):
    from infer_bt.mission.schema import load_mission

    text = ("name: r\nworld:\n  segments:\n    - {kind: corridor, length_m: 20}\nlegs:\n  - {name: a, end_m: 15, "
            "time_budget_s: 60}\nrobot: ros2\nros2:\n  cameras: [/l, /m, /r]\n  compressed: true\n  stale_s: 0.4\n")
    (tmp_path / "m.yaml").write_text(text)
    mission = load_mission(tmp_path / "m.yaml")
    assert mission.robot == "ros2" and Ros2Topics.of(mission.ros2).cameras == ("/l", "/m", "/r")
    (tmp_path / "m.yaml").write_text(text.replace("stale_s: 0.4", "stale_s: 0") .replace("robot: ros2", "robot: ros3"))
    code, _, err = run_cli("validate", tmp_path / "m.yaml")
    assert code == 2 and ":7: robot" in err


def test_a_robot_that_does_not_listen_for_commands_is_named():
    node = Node(DOMAIN + 4)
    topics = Ros2Topics()
    pubs = {t: node.publisher(t, m.Image, reliable=False) for t in topics.cameras}
    pubs[topics.odom] = node.publisher(topics.odom, m.Odometry, reliable=False)
    robot = ros2_robot(topics, node=Node(DOMAIN + 4), first_wait_s=1.0)
    publish(topics, pubs, 1.0)
    with pytest.raises(TimeoutError, match="nothing subscribes to /cmd_vel"):
        for _ in range(20):  # the sensors arrive, but no command could ever reach the robot
            publish(topics, pubs, 1.0)
            robot.observe()
