"""Lockstep batches (`eval --batch`): many runs ticked together, their policy steps served by one batched forward,
give the serial runs bit for bit (with ``batch_invariant`` too, each step alone); a fault stays its own run's."""

import json

import py_trees
import pytest

from infer_bt.bt.blackboard_space import BlackboardSpace
from infer_bt.evaluation.scenarios import evaluate
from infer_bt.mission.lockstep import run_lockstep, serve
from infer_bt.mission.runner import MissionRunner
from infer_bt.mission.schema import load_mission
from infer_bt.ood.batched_step import step_many
from infer_bt.ood.policy import shared_policy

TIMINGS = ("wall_time_s", "step_ms")


def without_timings(result: dict) -> dict:
    return {**result, "runs": [{k: v for k, v in r.items() if k not in TIMINGS} for r in result["runs"]],
            "table": [{k: v for k, v in r.items() if k not in TIMINGS} for r in result["table"]]}


def course(run: dict) -> tuple:
    """What a run did: its outcome, reason, legs, failures and events (kinds, times, details), its ticks."""
    return (run["outcome"], run["reason"], json.dumps(run["legs"]), json.dumps(run["failures"]),
            [(e["t_s"], e["kind"], e.get("detail")) for e in run["events"]], run["ticks"], run["distance_m"])


@pytest.fixture(scope="module")
def serial():
    missions = [load_mission("nf2_dead_end"), load_mission("nf2_local_minimum")]
    return missions, evaluate(missions, ["infer"], 2, split="test")


def test_a_batch_gives_the_serial_runs_bit_for_bit(serial):
    missions, ref = serial
    batched = evaluate(missions, ["infer"], 2, split="test", batch=3)  # 4 runs in 3 slots: one slot refills
    assert [course(r) for r in batched["runs"]] == [course(r) for r in ref["runs"]]
    # each run's posterior and decode are its own (`posterior_of_each`): the floats are the serial ones too
    assert json.dumps(without_timings(batched)) == json.dumps(without_timings(ref))


def test_a_batch_invariant_batch_gives_the_serial_runs_bit_for_bit(serial):
    missions, ref = serial
    batched = evaluate(missions, ["infer"], 2, split="test", batch=4, batch_invariant=True)
    assert json.dumps(without_timings(batched)) == json.dumps(without_timings(ref))


def test_each_tree_keeps_its_own_blackboard():
    py_trees.blackboard.Blackboard.set("/goal", "outside")
    a, b = BlackboardSpace(), BlackboardSpace()
    for space, value in ((a, 1), (b, 2)):
        with space:
            py_trees.blackboard.Blackboard.set("/goal", value)
    with a:
        assert py_trees.blackboard.Blackboard.get("/goal") == 1
    with b:
        assert py_trees.blackboard.Blackboard.get("/goal") == 2
    assert py_trees.blackboard.Blackboard.get("/goal") == "outside"


def test_a_job_that_raises_is_its_own_result_and_the_others_run():
    mission = load_mission("nf2_dead_end")

    def good(seed):
        return lambda policy_for: (MissionRunner(mission, "infer", seed, policy=policy_for(mission.policy)),
                                   lambda r: r.rec.outcome)

    def bad(policy_for):
        raise RuntimeError("no such robot")

    out = run_lockstep([good(0), bad, good(1)], batch=2)
    assert out[0] == out[2] == "help_requested"
    assert isinstance(out[1], RuntimeError) and "no such robot" in str(out[1])


def test_a_step_that_raises_is_a_fault_of_its_own_run_only(monkeypatch):
    base = shared_policy("default")
    mission = load_mission("nf2_dead_end")
    runners = [MissionRunner(mission, "infer", s, policy=base.fork()) for s in (0, 1)]
    observations = [r.robot.observe() for r in runners]
    bad = runners[1].policy

    def broken(*args, **kwargs):
        raise FloatingPointError("a NaN in the decoder")

    monkeypatch.setattr(bad, "step_output", broken)
    results = step_many([r.policy for r in runners], observations)
    assert results[0][0] is not None and results[0][1] is None
    assert results[1][0] is None and isinstance(results[1][1], FloatingPointError)


def test_forks_share_the_nets_and_keep_their_own_state():
    base = shared_policy("default")
    a, b = base.fork(), base.fork()
    assert a.model is base.model and a.detector is base.detector
    assert a.alarm is not b.alarm and a.alarm.change is not b.alarm.change
    mission = load_mission("nf2_dead_end")
    obs = MissionRunner(mission, "infer", 0, policy=a).robot.observe()
    a.step(obs)
    assert a.t == 1 and b.t == 0 and b.state is None


def test_serve_groups_the_requests_of_one_policy_and_fills_each(monkeypatch):
    from infer_bt.bt.services import StepRequest

    base = shared_policy("default")
    mission = load_mission("nf2_dead_end")
    runners = [MissionRunner(mission, "infer", s, policy=base.fork()) for s in (0, 1, 2)]
    requests = []
    for r in runners:
        req = StepRequest(r.policy)
        req.observation = r.robot.observe()
        requests.append(req)
    serve(requests)
    assert all(req.perception is not None and req.error is None for req in requests)
    alone = [base.fork().step(req.observation) for req in requests]
    for req, p in zip(requests, alone):
        assert abs(req.perception.score - p.score) < 1e-4 and req.perception.ood == p.ood


def test_campaign_on_the_command_line_gives_the_same_report_batched(tmp_path, run_cli):
    code, _, err = run_cli("campaign", "--routes", "2", "--length", "100", "--json", tmp_path / "serial.json")
    assert code == 0, err
    code, _, err = run_cli("campaign", "--routes", "2", "--length", "100", "--batch", "2", "--json",
                           tmp_path / "batched.json")
    assert code == 0, err
    serial, batched = (json.loads((tmp_path / f).read_text())["campaigns"][0] for f in ("serial.json", "batched.json"))
    strip = lambda rows: [{k: v for k, v in r.items() if k not in TIMINGS} for r in rows]  # noqa: E731
    assert strip(batched["runs"]) == strip(serial["runs"])
    assert batched["report"] == serial["report"]


def test_a_batch_below_one_is_bad_input(run_cli):
    code, _, err = run_cli("eval", "nf2_dead_end", "--trees", "infer", "--seeds", "1", "--batch", "0")
    assert code == 2 and "--batch" in err


def test_batches_on_two_workers_give_the_serial_sweep(serial):
    missions, ref = serial
    batched = evaluate(missions, ["infer"], 2, split="test", batch=2, workers=2)  # a chunk of two runs per worker
    assert json.dumps(without_timings(batched)) == json.dumps(without_timings(ref))
