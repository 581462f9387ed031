"""Benchmarks behind ``infer-bt bench``: they measure and report, never assert."""

from __future__ import annotations

import copy
import tempfile
import time
from pathlib import Path

import numpy as np

from .threads import hold_threads


def bench_sim(frames: int = 400) -> dict[str, float]:
    """Render rate (three cameras per frame) at two resolutions, and end-to-end collection throughput."""
    from .data.collect import collect
    from .mission.schema import builtin_mission
    from .sim.render import CameraRig
    from .sim.renderers import make_renderer
    from .sim.world import build_world

    hold_threads(1)
    figures: dict[str, float] = {}
    spec = builtin_mission("campus").world
    t0 = time.perf_counter()
    for seed in range(5):
        world = build_world(spec, seed)
    figures["build_ms_300m"] = (time.perf_counter() - t0) / 5 * 1e3
    route = world.route
    poses = [route.pose_at(s) for s in np.linspace(0.0, route.length, frames)]
    for w, h in ((64, 48), (96, 72)):
        # the compiled renderer (what robots draw with) and the numpy reference, in alternating batches of a
        # fifth of the poses each: this machine's speed drifts, and alternating keeps the ratio honest
        renderers = {"": make_renderer(world, CameraRig(width=w, height=h), "compiled"),
                     "_numpy": make_renderer(world, CameraRig(width=w, height=h), "numpy")}
        spent = {k: 0.0 for k in renderers}
        for r in renderers.values():
            r.render(poses[0])
        for batch in np.array_split(np.arange(frames), 5):
            for k, r in renderers.items():
                t0 = time.perf_counter()
                for i in batch:
                    r.render(poses[i])
                spent[k] += time.perf_counter() - t0
        for k in renderers:
            figures[f"render_fps_3x{w}x{h}{k}"] = frames / spent[k]
        figures[f"render_speedup_3x{w}x{h}"] = spent["_numpy"] / spent[""]
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        manifest = collect(d, episodes=3, seed=0, steps=200)
        figures["collect_frames_per_s"] = manifest["counts"]["frames"] / (time.perf_counter() - t0)
    return figures


def _import_gradcam_library():
    """Import pytorch-grad-cam for the comparison (benchmark only; not a runtime dependency).

    pytorch-grad-cam imports torchvision at package import, but only its image utilities and detection targets use
    it. torchvision has no build that imports beside this project's torch 2.13 CPU wheel, so when it is missing a
    placeholder module stands in for those unused imports; GradCAM itself is the library's own code.
    """
    import importlib
    import sys
    import types

    try:
        importlib.import_module("torchvision")
    except ImportError:
        import importlib.abc
        import importlib.machinery

        class _Placeholder(types.ModuleType):
            def __getattr__(self, name: str):
                if name.startswith("__"):
                    raise AttributeError(name)
                return object

        class _Finder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
            def find_spec(self, fullname, path, target=None):
                if fullname == "torchvision" or fullname.startswith("torchvision."):
                    return importlib.machinery.ModuleSpec(fullname, self, is_package=True)
                return None

            def create_module(self, spec):
                m = _Placeholder(spec.name)
                m.__path__ = []
                return m

            def exec_module(self, module):
                pass

        sys.meta_path.insert(0, _Finder())
    from pytorch_grad_cam import GradCAM

    return GradCAM


def _interleaved(runs: dict, reps: int, batch: int = 25) -> dict[str, float]:
    """Per-call milliseconds of each function, timed in alternating batches and reported as the median batch.

    This machine's speed drifts by 20-30 % over seconds (a shared VM), so timing one function after another skews
    their ratio; alternating batches gives each the same conditions, and the median drops the slow spells.
    """
    for fn in runs.values():
        for i in range(max(50, reps // 4)):  # warm-up: the first hundred calls run up to 30 % slower
            fn(i)
    times: dict[str, list[float]] = {name: [] for name in runs}
    for r in range(max(1, reps // batch)):
        for name, fn in runs.items():
            t0 = time.perf_counter()
            for i in range(batch):
                fn(r * batch + i)
            times[name].append((time.perf_counter() - t0) / batch * 1e3)
    return {name: float(np.median(t)) for name, t in times.items()}


def bench_policy(model: str = "default", reps: int = 200) -> dict[str, float | str | None]:
    """Per-step latency on one thread: plain forward, the full OOD-aware step, and pytorch-grad-cam's GradCAM."""
    import torch

    from .ood.alarm import Alarm
    from .ood.policy import OODAwarePolicy
    from .policy.model import kl_divergence, to_input
    from .robot import Observation
    from .sim.robot import SimRobot
    from .sim.spec import SegmentSpec, WorldSpec

    hold_threads(1)  # what every CLI entry point holds
    policy = OODAwarePolicy.load(model)
    net = policy.model
    # consecutive frames of the built-in simulator driving on (the change channel's cost depends on how much of each
    # frame the previous one explains; the networks' does not depend on content)
    robot = SimRobot(WorldSpec(style="campus", segments=[SegmentSpec(kind="park", length_m=30.0)]), seed=0,
                     rig=net.cfg.rig())
    obs = []
    for _ in range(16):
        o = robot.observe()
        obs.append(Observation(images=o.images.copy(), pose=np.asarray(o.pose, float).copy(), t=float(o.t)))
        robot.command(0.6, 0.05)
    frames = [o.images for o in obs]

    def timed(fn) -> float:
        for i in range(max(50, reps // 4)):  # warm-up: the first hundred calls on this machine run up to 30 % slower
            fn(i)
        t0 = time.perf_counter()
        for i in range(reps):
            fn(i)
        return (time.perf_counter() - t0) / reps * 1e3

    state = {"h": None}

    def forward(i):
        with torch.no_grad():
            act, _, _, state["h"] = net(to_input(frames[i % 16])[None, None], state["h"])

    # the step with every calibrated detector (the posterior ones run Grad-CAM for their heatmap), each its own policy
    # with its own alarm as a run loads it (the change channel included where it has one); a detector fitted without
    # a band of its own steps under the default's band
    def stepper(name: str, det) -> OODAwarePolicy:
        if name == policy.detector_name:
            return policy
        try:
            return OODAwarePolicy.load(model, name)
        except ValueError:
            return OODAwarePolicy(net, det, Alarm(policy.band, copy.deepcopy(policy.onset)), policy.bins)

    steppers = {name: stepper(name, det) for name, det in policy.calibrated_detectors().items()}
    runs = {"forward": forward, **{name: (lambda i, p=p: p.step(obs[i % 16])) for name, p in steppers.items()}}
    per_call = _interleaved(runs, reps)
    figures: dict[str, float | str | None] = {"forward_ms": per_call["forward"], "step_ms": per_call[policy.detector_name],
                                              "score": policy.detector_name, "detector": policy.detector_name}
    figures.update({f"step_{name}_ms": per_call[name] for name in steppers})
    figures["step_over_forward"] = figures["step_ms"] / figures["forward_ms"]
    figures.update({f"step_{name}_over_forward": per_call[name] / per_call["forward"] for name in steppers})

    class KLModel(torch.nn.Module):
        """The policy's encoder + bottleneck, returning the KL as the 'logit' pytorch-grad-cam explains."""

        def __init__(self):
            super().__init__()
            self.encoder, self.net = net.encoder, net

        def forward(self, x):  # x: [B, 9, H, W] — the library expects an image batch, not [B, 3, 3, H, W]
            mu, logvar = self.net.bottleneck(self.encoder(x.view(x.shape[0], 3, 3, *x.shape[2:])))
            return kl_divergence(mu, logvar)[:, None]

    try:
        GradCAM = _import_gradcam_library()
        kl_model = KLModel()
        for p in kl_model.parameters():
            p.requires_grad_(True)
        cam = GradCAM(model=kl_model, target_layers=[net.encoder.net])
        target = [lambda out: out[0]]
        figures["gradcam_library_ms"] = timed(
            lambda i: cam(input_tensor=to_input(frames[i % 16])[None].flatten(1, 2), targets=target))
        cam.activations_and_grads.release()
        for p in net.parameters():
            p.requires_grad_(False)
    except Exception as e:  # noqa: BLE001 - the comparison is optional; say why it is missing
        figures["gradcam_library_ms"] = None
        figures["gradcam_library_note"] = f"pytorch-grad-cam unavailable: {type(e).__name__}: {e}"
    return figures


def bench_tree(ticks: int = 3000, mission: str = "campus_300m") -> dict[str, float | str | None]:
    """Tree tick overhead with perception excluded (a scripted policy, its own step time subtracted; the robot is the
    recording fake), and the whole-run real-time factor of ``campus_300m`` with the informed tree and the shipped model
    (no logging) — as shipped (under its realism preset), without its failures (the full 300 m) and in the ideal
    world; the median of three runs of each."""

    from .bt.services import tick_once
    from .mission.runner import MissionRunner
    from .mission.schema import load_mission
    from .testing import ScriptedPolicy, TreeHarness

    hold_threads(1)  # what every CLI entry point holds
    script = "ok*200, ood:R*3, ok*60, ood:M*3, ok*100"
    h = TreeHarness("infer", ScriptedPolicy(", ".join([script] * (ticks // 366 + 1))), prefill=[(0.5, 0.0)] * 100,
                    params={"t_max_tries": 20})  # the range's top: the tree keeps recovering
    h.tick(5)  # warm up
    t0 = time.perf_counter()
    for _ in range(ticks):  # the runner's tick, without the harness's per-tick bookkeeping
        tick_once(h.tree, h.guard)
    per_tick = (time.perf_counter() - t0) / ticks
    p, obs = ScriptedPolicy("ok"), h.robot.observe()
    t0 = time.perf_counter()
    for _ in range(ticks):
        p.step(obs)
    perception = (time.perf_counter() - t0) / ticks
    m = load_mission(mission)
    # the median of three runs each: one run's factor moves by 10-20 % with this machine's drifting speed; the
    # numpy renderer's runs alternate with the compiled one's
    recs, recs_numpy = [], []
    for _ in range(3):
        recs.append(MissionRunner(m, "infer", 0).run())
        recs_numpy.append(MissionRunner(m, "infer", 0, renderer="numpy").run())
    nominals = [MissionRunner(m.model_copy(update={"failures": []}), "infer", 0).run() for _ in range(3)]
    ideal = m.model_copy(update={"realism": m.realism.model_validate({"preset": "ideal"})})
    rtf_ideal = [round(r.sim_time_s / r.wall_time_s, 1) for r in (MissionRunner(ideal, "infer", 0).run() for _ in range(3))]
    rtf = [round(r.sim_time_s / r.wall_time_s, 1) for r in recs]
    rtf_numpy = [round(r.sim_time_s / r.wall_time_s, 1) for r in recs_numpy]
    rtf_nominal = [round(r.sim_time_s / r.wall_time_s, 1) for r in nominals]
    rec = recs[int(np.argsort(rtf)[1])]
    nominal = nominals[int(np.argsort(rtf_nominal)[1])]
    return {
        "tick_overhead_ms": round((per_tick - perception) * 1e3, 4),
        "tick_with_scripted_perception_ms": round(per_tick * 1e3, 4),
        "realtime_factor": round(rec.sim_time_s / rec.wall_time_s, 1),
        "campus_outcome": rec.outcome,
        "campus_sim_time_s": round(rec.sim_time_s, 1),
        "campus_wall_time_s": round(rec.wall_time_s, 2),
        "realtime_factor_runs": rtf,
        "realism": m.realism.preset,
        "realtime_factor_ideal": float(np.median(rtf_ideal)),
        "realtime_factor_ideal_runs": rtf_ideal,
        "realtime_factor_numpy_renderer": float(np.median(rtf_numpy)),
        "realtime_factor_numpy_renderer_runs": rtf_numpy,
        "realtime_factor_without_failures": round(nominal.sim_time_s / nominal.wall_time_s, 1),
        "realtime_factor_without_failures_runs": rtf_nominal,
        "without_failures_outcome": nominal.outcome,
        "without_failures_distance_m": round(nominal.distance_m, 1),
    }


def bench_run(mission: str = "campus_300m", tree: str = "infer") -> dict[str, float | str | None]:
    """Real-time factor of one run of ``mission`` with the shipped model: no observers, recording to an .rrd, and
    with the live view (drawn to a discarded terminal). Also the same three over the full route without failures
    with the plain policy (il_only), so the figure covers 300 m whatever the detector does."""
    import io

    from rich.console import Console

    from .mission.runner import MissionRunner, load_policy
    from .mission.schema import load_mission
    from .viz.live import LiveView
    from .viz.rerun_log import RerunLogger

    hold_threads(1)  # what every CLI entry point holds
    m = load_mission(mission)
    policy = load_policy(m.policy)
    out: dict[str, float | str | None] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, spec, tr in (("", m, tree), ("_il_only_without_failures", m.model_copy(update={"failures": []}), "il_only")):
            for key, make in (("realtime_factor", lambda: []),
                              ("realtime_factor_rerun", lambda: [RerunLogger(save=Path(tmp) / "run.rrd")]),
                              ("realtime_factor_live", lambda: [LiveView(Console(file=io.StringIO(), force_terminal=True))])):
                rec = MissionRunner(spec, tr, 0, policy=policy, observers=make()).run()  # as `infer-bt run` does
                out[key + label] = round(rec.sim_time_s / rec.wall_time_s, 1)
                if key == "realtime_factor_rerun":
                    out["rrd_mb" + label] = round((Path(tmp) / "run.rrd").stat().st_size / 1e6, 1)
            out["sim_time_s" + label] = round(rec.sim_time_s, 1)
            out["outcome" + label] = rec.outcome
    out.update(bench_busy())
    return out


def cli_wall_time(mission: str, extra: tuple[str, ...] = (), busy: bool = False) -> float:
    """The run loop's wall time (the summary's ``wall_time_s``) of ``infer-bt run MISSION`` in a fresh process — the
    CLI's own code path and thread settings — optionally with another process keeping one core busy."""
    import json
    import subprocess
    import sys

    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "s.json"
            subprocess.run([sys.executable, "-m", "infer_bt.cli", "run", mission, "--quiet", "--json", str(out), *extra],
                           check=True, capture_output=True)
            return float(json.loads(out.read_text())["wall_time_s"])
    finally:
        if spinner is not None:
            spinner.kill()
            spinner.wait()


def bench_busy(mission: str = "nf2_local_minimum", reps: int = 2) -> dict[str, float]:
    """The CLI's run with one other core kept busy against a quiet run (alternating, median of ``reps`` each)."""
    quiet, busy = [], []
    for _ in range(reps):
        quiet.append(cli_wall_time(mission))
        busy.append(cli_wall_time(mission, busy=True))
    q, b = float(np.median(quiet)), float(np.median(busy))
    return {"cli_wall_s_quiet": round(q, 2), "cli_wall_s_one_core_busy": round(b, 2), "busy_over_quiet": round(b / q, 2)}


def _rss_mb() -> float:
    """This process's resident memory now (Linux /proc), else its peak (getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            import os

            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def bench_soak(runs: int = 10, first: int = 0, preset: str = "realistic",
               on_run=None) -> dict[str, float | str | None | list]:
    """``runs`` campaign routes (the dev stream's, from its ``first``-th: `evaluation.campaign.draw_route`) in one
    process, recording to Rerun: crashes, outcomes, and the resident memory at the start and end of each run. A leak
    in the recording, the blackboard, the action buffer or the onset tracker shows as memory that grows run after
    run."""
    import gc

    from .evaluation.campaign import draw_route
    from .mission.runner import MissionRunner, load_policy
    from .viz.rerun_log import RerunLogger

    hold_threads(1)
    policy = load_policy("default")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            m = draw_route("dev", first + i, preset=preset)
            gc.collect()
            start = _rss_mb()
            try:
                rec = MissionRunner(m, policy=policy, observers=[RerunLogger(save=Path(tmp) / "soak.rrd")]).run()
                row = {"run": i, "seed": m.seed, "outcome": rec.outcome, "distance_m": round(rec.distance_m, 1),
                       "sim_time_s": round(rec.sim_time_s, 1), "wall_time_s": round(rec.wall_time_s, 1),
                       "crash": rec.outcome == "error", "reason": rec.reason if rec.outcome == "error" else None}
            except Exception as e:  # noqa: BLE001 - a crash is what a soak counts, not what stops it
                row = {"run": i, "seed": m.seed, "outcome": "crash", "crash": True, "reason": f"{type(e).__name__}: {e}"}
            gc.collect()
            row.update(rss_start_mb=round(start, 1), rss_end_mb=round(_rss_mb(), 1))
            rows.append(row)
            if on_run:
                on_run(row)
    ends = [r["rss_end_mb"] for r in rows]
    growth = (ends[-1] - ends[0]) / ends[0] if len(ends) > 1 else 0.0
    growth_2 = (ends[-1] - ends[1]) / ends[1] if len(ends) > 2 else 0.0  # the first two runs meet new code paths
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    return {"runs": runs, "crashes": sum(r["crash"] for r in rows), "outcomes": outcomes,
            "rss_first_run_end_mb": ends[0], "rss_last_run_end_mb": ends[-1],
            "rss_growth_from_first_run_end": round(growth, 4), "rss_growth_from_second_run_end": round(growth_2, 4),
            "sim_time_s_total": round(sum(r.get("sim_time_s", 0.0) for r in rows), 1), "per_run": rows}


def bench_campaign(routes: int = 32, length_m: float = 100.0, batch: int = 16, preset: str = "realistic",
                   on_mode=None) -> dict:
    """Campaign throughput, in route-metres driven per core-second, on the same ``routes`` dev routes run three
    ways in one call: serially, on two worker processes, and ``batch`` at a time in lockstep in one process
    (`mission.lockstep`). Each mode's wall time counts once per core it used; whether each mode's routes ended as
    the serial ones did is reported beside (the lockstep's floats may round differently: `ood.batched_step`)."""
    from .evaluation.campaign import campaign
    from .mission.runner import load_policy
    from .ood.policy import sharing

    hold_threads(1)  # what every CLI entry point holds
    policy = load_policy("default")
    modes = {"serial": dict(workers=1), "workers_2": dict(workers=2), f"batch_{batch}": dict(workers=1, batch=batch)}
    cores = {"serial": 1, "workers_2": 2, f"batch_{batch}": 1}
    out: dict = {"routes": routes, "length_m": length_m, "preset": preset}
    courses = {}
    with sharing({("default", None): policy}):
        for name, kw in modes.items():
            t0 = time.perf_counter()
            r = campaign(routes, "dev", length_m, preset, **kw)
            wall = time.perf_counter() - t0
            metres = sum(row["distance_m"] for row in r["runs"])
            courses[name] = [(row["outcome"], row.get("reason"), [e["kind"] for e in row["events"]]) for row in r["runs"]]
            out[f"{name}_wall_s"] = round(wall, 1)
            out[f"{name}_route_m_per_core_s"] = round(metres / (wall * cores[name]), 3)
            if on_mode:
                on_mode(name)
    base = out["serial_route_m_per_core_s"]
    for name in modes:
        if name != "serial":
            out[f"{name}_over_serial"] = round(out[f"{name}_route_m_per_core_s"] / base, 2)
            out[f"{name}_same_outcomes_as_serial"] = courses[name] == courses["serial"]
    return out
