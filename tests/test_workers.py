"""Sweeps on workers: the same results, in the same order, for any number of workers or on Ray; a failed job does
not sink the sweep; every entry point holds the measured thread settings."""

import json
import math

import pytest

from infer_bt.evaluation.scenarios import evaluate
from infer_bt.mission.schema import load_mission
from infer_bt.workers import JobError, run_jobs

TIMINGS = ("wall_time_s", "step_ms")  # wall-clock figures: the only parts of a result that may differ


def without_wall_time(result: dict) -> dict:
    return {**result, "runs": [{k: v for k, v in r.items() if k not in TIMINGS} for r in result["runs"]],
            "table": [{k: v for k, v in r.items() if k not in TIMINGS} for r in result["table"]]}


@pytest.fixture(scope="module")
def serial_sweep():
    missions = [load_mission("nf2_dead_end")]
    return missions, evaluate(missions, ["infer"], 2, split="test")


def test_two_workers_give_the_serial_sweep_byte_for_byte(serial_sweep):
    missions, serial = serial_sweep
    parallel = evaluate(missions, ["infer"], 2, split="test", workers=2)
    assert [r["seed"] for r in parallel["runs"]] == [100_000, 100_001]
    assert json.dumps(without_wall_time(parallel)) == json.dumps(without_wall_time(serial))


def test_skip_starts_further_into_the_split_and_gives_those_seeds_runs(serial_sweep):
    missions, serial = serial_sweep
    later = evaluate(missions, ["infer"], 1, split="test", skip=1)
    assert later["first_seed"] == 100_001 and [r["seed"] for r in later["runs"]] == [100_001]
    assert json.dumps(without_wall_time(later)["runs"][0]) == json.dumps(without_wall_time(serial)["runs"][1])


@pytest.fixture
def local_ray_cluster():
    """A Ray head started for the test and stopped after it, on 127.0.0.1 (usage reports off): its address."""
    import os
    import signal
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    ray_cli = [sys.executable, "-c", "import sys; from ray.scripts.scripts import main; sys.argv[0] = 'ray'; main()"]
    head = subprocess.Popen([*ray_cli, "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
                             "--port", str(port), "--num-cpus", "2", "--include-dashboard", "false",
                             "--disable-usage-stats"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, env=env)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        import ray

        ray.shutdown()
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait(15)


def test_a_local_ray_cluster_gives_the_serial_sweep_byte_for_byte(serial_sweep, local_ray_cluster):
    missions, serial = serial_sweep
    on_ray = evaluate(missions, ["infer"], 2, split="test", ray=local_ray_cluster)
    assert json.dumps(without_wall_time(on_ray)) == json.dumps(without_wall_time(serial))
    batched = evaluate(missions, ["infer"], 2, split="test", ray=local_ray_cluster, batch=2, batch_invariant=True)
    assert json.dumps(without_wall_time(batched)) == json.dumps(without_wall_time(serial))


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failed_job_is_reported_in_its_place_and_the_others_run(workers):
    done = []
    out = run_jobs(math.sqrt, [4.0, -1.0, 9.0], workers=workers, on_done=lambda i, r: done.append(i))
    assert out[0] == 2.0 and out[2] == 3.0 and sorted(done) == [0, 1, 2]
    assert isinstance(out[1], JobError) and out[1].kind == "ValueError" and "math domain error" in str(out[1])


def test_a_failed_run_is_a_row_of_the_table_not_the_end_of_the_sweep(monkeypatch):
    from infer_bt.evaluation import scenarios

    real = scenarios.run_scenario

    def flaky(job):
        if job[2] == 1:
            raise RuntimeError("the simulator fell over")
        return real(job)

    monkeypatch.setattr(scenarios, "run_scenario", flaky)
    result = evaluate([load_mission("nf2_dead_end")], ["infer"], 2)
    assert [r["outcome"] for r in result["runs"]] == ["help_requested", "error"]
    assert "the simulator fell over" in result["runs"][1]["reason"]
    assert result["table"][0]["outcomes"] == {"error": 1, "help_requested": 1}


def test_collect_on_two_workers_writes_the_same_dataset(tmp_path):
    from infer_bt.data.collect import collect
    from infer_bt.sim.render import CameraRig

    tiny = {"steps": 12, "rig": CameraRig(width=32, height=24), "length_m": 12.0}
    a = collect(tmp_path / "a", episodes=3, seed=5, **tiny)
    b = collect(tmp_path / "b", episodes=3, seed=5, workers=2, **tiny)
    assert a == b
    for e in a["episodes"]:
        assert (tmp_path / "a" / e["file"]).read_bytes() == (tmp_path / "b" / e["file"]).read_bytes()


def test_the_cli_holds_torch_and_blas_to_one_thread(run_cli, tmp_path):
    import torch
    from threadpoolctl import threadpool_info

    torch.set_num_threads(2)
    code, _, err = run_cli("run", "nf2_dead_end", "--quiet", "--json", tmp_path / "s.json")
    assert code == 0, err
    assert torch.get_num_threads() == 1
    assert all(pool["num_threads"] == 1 for pool in threadpool_info()), threadpool_info()
