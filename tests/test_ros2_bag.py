"""`run --bag` records the run as a ROS 2 bag (MCAP) that rosbags opens: every topic, one message per tick (the help
request once), each readable with the ROS 2 typestore."""

import json

import pytest

rosbag2 = pytest.importorskip("rosbags.rosbag2")
typesys = pytest.importorskip("rosbags.typesys")


def test_a_bag_holds_every_topic_with_a_message_per_tick(tmp_path, run_cli):
    bag = tmp_path / "run_bag"
    code, _, err = run_cli("run", "nf2_dead_end", "--bag", bag, "--json", tmp_path / "run.json", "--quiet")
    assert code == 0, err
    ticks = json.loads((tmp_path / "run.json").read_text())["ticks"]
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    with rosbag2.Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        decoded = {}
        for conn, _, raw in reader.messages():
            decoded.setdefault(conn.topic, store.deserialize_cdr(raw, conn.msgtype))
    per_tick = ["/camera/left/image_raw", "/camera/middle/image_raw", "/camera/right/image_raw", "/odom", "/cmd_vel",
                "/infer/status"]
    assert all(counts[t] == ticks for t in per_tick) and counts["/infer/help"] == 1
    assert types["/odom"] == "nav_msgs/msg/Odometry" and types["/cmd_vel"] == "geometry_msgs/msg/Twist"
    img = decoded["/camera/middle/image_raw"]
    assert (img.height, img.width, img.encoding) == (48, 64, "rgb8")
    assert decoded["/infer/help"].data.startswith("OOD persists") and "active" in json.loads(decoded["/infer/status"].data)
    assert [p.name for p in bag.iterdir()] and not list(tmp_path.glob(".*partial*"))  # moved into place, whole


def test_a_bag_that_exists_is_refused(tmp_path, run_cli):
    (tmp_path / "b").mkdir()
    code, _, err = run_cli("run", "nf2_dead_end", "--bag", tmp_path / "b")
    assert code == 2 and "exists" in err
