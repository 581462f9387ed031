"""The whole stack as two processes on loopback, as on a robot: `infer-bt sim-serve --lockstep` serves the simulator
as a ROS 2 robot, and `infer-bt run --robot ros2` drives it. The run equals the in-process one; a server killed
mid-run stops the executive with a reason naming the silent topic, and the summary is still written."""

import json
import os
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip("cyclonedds")

DOMAIN = 10 + os.getpid() % 90


def serve(mission, domain, *extra):
    return subprocess.Popen([sys.executable, "-m", "infer_bt.cli", "sim-serve", mission, "--domain-id", str(domain),
                             "--idle-timeout", "5", *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.parametrize("mission,outcome", [("nf2_dead_end", "help_requested"), ("nf2_local_minimum", "completed")])
def test_two_processes_in_lockstep_give_the_in_process_run(tmp_path, run_cli, mission, outcome):
    from infer_bt.ros2.dds import Node
    from infer_bt.ros2.messages import String

    domain = DOMAIN + (mission == "nf2_local_minimum")
    status = Node(domain).subscription("/infer/status", String, reliable=True, depth=2000)  # anyone may watch
    server = serve(mission, domain, "--lockstep")
    try:
        code, _, err = run_cli("run", mission, "--robot", "ros2", "--no-realtime", "--domain-id", domain,
                               "--json", tmp_path / "ros2.json", "--quiet")
    finally:
        server.wait(timeout=30)
    assert code == 0, err
    code, _, err = run_cli("run", mission, "--json", tmp_path / "sim.json", "--quiet")
    assert code == 0, err
    ros2, sim = (json.loads((tmp_path / f).read_text()) for f in ("ros2.json", "sim.json"))
    assert ros2["outcome"] == sim["outcome"] == outcome and ros2["reason"] == sim["reason"]
    assert ros2["events"] == sim["events"] and ros2["ticks"] == sim["ticks"]
    assert ros2["ground_truth"] is False and "ground_truth" not in sim
    seen = [json.loads(msg.data) for msg in status.take(N=2000)]
    assert seen and seen[-1]["outcome"] == outcome and {"active", "statuses", "score", "bound", "ood_bins"} <= set(seen[0])


def test_a_server_killed_mid_run_stops_the_executive_naming_the_silent_topic(tmp_path, run_cli):
    from infer_bt.ros2.dds import Node
    from infer_bt.ros2.messages import Odometry, String

    server = serve("nf2_local_minimum", DOMAIN + 2)
    status = Node(DOMAIN + 2).subscription("/infer/status", String, reliable=True, depth=2000)
    odom = Node(DOMAIN + 2).subscription("/odom", Odometry)
    started = time.monotonic()  # a real-time run finds a server silent that is still starting up: wait for it
    while not odom.take(N=1) and server.poll() is None and time.monotonic() - started < 60:
        time.sleep(0.05)
    killed = []

    def kill():  # once the executive has driven 20 ticks (its status says so)
        seen = 0
        while seen < 20 and server.poll() is None:
            seen += len(status.take(N=100))
            time.sleep(0.01)
        server.kill()
        killed.append(time.monotonic())

    threading.Thread(target=kill, daemon=True).start()
    code, _, err = run_cli("run", "nf2_local_minimum", "--robot", "ros2", "--domain-id", DOMAIN + 2, "--stale-s", "0.35",
                           "--json", tmp_path / "run.json", "--quiet")  # 0.35: room for a busy machine's jitter
    ended = time.monotonic()
    server.wait(timeout=10)
    assert code == 0, err
    d = json.loads((tmp_path / "run.json").read_text())
    assert d["outcome"] == "help_requested" and " silent for 0." in d["reason"], d["reason"]
    assert d["reason"].startswith(("camera /camera/", "odometry /odom"))
    assert float(d["reason"].rsplit("for ", 1)[1].split(" s")[0]) <= 0.5  # stopped within 0.5 s of the silence
    assert killed and ended - killed[0] < 2.0 and d["realtime"]["ticks"] > 20
