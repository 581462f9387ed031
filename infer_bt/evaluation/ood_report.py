"""The OOD report: per-frame detection AUROC per failure type, band false alarms, and side-bin accuracy.

Frames come from held-out *test-split* worlds of every segment kind, in familiar (training-like) and novel styles.
At regularly spaced poses along an expert drive, each nominal frame is paired with failure frames rendered from
the very same pose: black cameras, a close pedestrian on the left / right (0.5-1.5 m, 30-60°: in the side camera), a dead-end
barrier 1-3 m ahead, local-minimum clutter 1-3 m ahead. AUROC compares each type with the nominal frames of the
same style group (``auroc`` averages the two groups; ``auroc_by_group`` gives both) and ``novel_style`` compares
novel-style nominal frames with familiar ones.
"""

from __future__ import annotations

import io
from collections import defaultdict
from pathlib import Path
from typing import Callable

import numpy as np

from ..data.collect import KINDS, episode_world
from ..ood.band import chunk, sustained
from ..ood.policy import OODAwarePolicy
from ..robot import Observation
from ..sim.expert import Expert
from ..sim.failures import place_dead_end, place_local_minimum
from ..sim.pedestrians import Crowd, close_pedestrian
from ..sim.render import CameraRig
from ..sim.robot import SimRobot
from ..sim.style import FAMILIAR_STYLES, NOVEL_STYLES

TYPES = ("sensor_failure", "pedestrian_left", "pedestrian_right", "dead_end", "local_minimum")
GROUPS = {"familiar": FAMILIAR_STYLES, "novel": NOVEL_STYLES}
SIDE_BIN = {"left": 0, "right": 2}


def auroc(negatives: np.ndarray, positives: np.ndarray) -> float:
    """Area under the ROC curve: P(positive scores above negative), ties counting half (Mann-Whitney)."""
    neg, pos = np.asarray(negatives, float), np.asarray(positives, float)
    if len(neg) == 0 or len(pos) == 0:
        return float("nan")
    allv = np.concatenate([neg, pos])
    order = allv.argsort(kind="mergesort")
    ranks = np.empty(len(allv))
    sorted_v = allv[order]
    # average ranks over ties
    i = 0
    while i < len(sorted_v):
        j = i
        while j + 1 < len(sorted_v) and sorted_v[j + 1] == sorted_v[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    r_pos = ranks[len(neg):].sum()
    return float((r_pos - len(pos) * (len(pos) + 1) / 2.0) / (len(pos) * len(neg)))


def roc_curve(negatives: np.ndarray, positives: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    thr = np.unique(np.concatenate([negatives, positives]))[::-1]
    fpr = np.array([0.0] + [(negatives >= t).mean() for t in thr] + [1.0])
    tpr = np.array([0.0] + [(positives >= t).mean() for t in thr] + [1.0])
    return fpr, tpr


def report_frames(seeds: int, rig: CameraRig | None = None, every: int = 12, warmup: int = 25, steps: int = 170,
                  first_seed: int = 0):
    """Yield ``(group, type, images, side)`` for nominal and failure frames at shared poses (deterministic), in the
    worlds of seeds ``first_seed …`` (the seed split's stream)."""
    rig = rig or CameraRig()
    for seed in range(first_seed, first_seed + seeds):
        for k, _ in enumerate(KINDS):
            for group, styles in GROUPS.items():
                style = styles[seed % len(styles)]
                spec, wseed = episode_world(seed, "test", seed * len(KINDS) + k, style, 40.0, 12.0)
                robot = SimRobot(spec, seed=wseed, rig=rig)
                world = robot.world
                expert = Expert(world.route)
                rng = np.random.default_rng([wseed, 9])
                for tick in range(steps):
                    if tick >= warmup and tick % every == 0:
                        pose, s = robot.pose.copy(), robot.s
                        nominal = robot.observe().images
                        yield group, "nominal", nominal, None
                        yield group, "sensor_failure", np.zeros_like(nominal), None
                        for side in ("left", "right"):
                            ped = close_pedestrian(pose, side, rng.uniform(0.5, 1.5), rng.uniform(30, 60), 0.0, world.style, rng)
                            crowd = Crowd([*robot.crowd.visible, ped])
                            yield group, f"pedestrian_{side}", robot.renderer.render(pose, crowd.dynamic(pose[:2])), side
                        for ftype in ("dead_end", "local_minimum"):
                            mark = world.mark()
                            at = s + rng.uniform(1.0, 3.0)
                            if ftype == "dead_end":
                                place_dead_end(world, at)
                            else:
                                place_local_minimum(world, at, str(rng.choice(["left", "right"])))
                            yield group, ftype, robot.renderer.render(pose, robot.crowd.dynamic(pose[:2])), None
                            world.restore(mark)
                    robot.command(*expert.act(robot.pose, robot.pedestrian_states()))


def nominal_windows(policy: OODAwarePolicy, seeds: int, T: int, rig: CameraRig | None = None,
                    first_seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Held-out nominal drives (familiar styles) cut into windows that each start at a reset.

    Returns:
        (the detector's score per tick ``[n, T]``, its OOD flag per tick ``[n, T]``: either channel, as deployed).
    """
    series, flags = [], []
    for seed in range(first_seed, first_seed + seeds):
        for k, _ in enumerate(KINDS):
            spec, wseed = episode_world(1000 + seed, "test", k, None, 60.0, 12.0)
            robot = SimRobot(spec, seed=wseed, rig=rig or CameraRig())
            expert = Expert(robot.world.route)
            kls, ood = [], []
            policy.reset()
            for tick in range(2 * T):
                if tick % T == 0:
                    policy.reset()
                p = policy.step(robot.observe())
                kls.append(p.score)
                ood.append(float(p.ood))
                robot.command(*expert.act(robot.pose, robot.pedestrian_states()))
            series.append(np.array(kls))
            flags.append(np.array(ood))
    return chunk(series, T), chunk(flags, T).astype(bool)


def build_report(policy: OODAwarePolicy, seeds: int = 6, on_progress: Callable[[int], None] | None = None,
                 first_seed: int = 0) -> tuple[dict, dict]:
    """Score every report frame; returns (the contract's JSON object, raw scores and examples for plots).
    ``first_seed`` picks the seed split (`evaluation.scenarios.SPLIT_FIRST_SEED`)."""
    rig = policy.model.cfg.rig()
    scores: dict = defaultdict(list)
    kls: dict = defaultdict(list)
    frames: dict = defaultdict(list)
    bins: dict = defaultdict(list)
    examples: dict = {}
    n = 0
    for group, ftype, images, side in report_frames(seeds, rig, first_seed=first_seed):
        policy.reset()
        p = policy.step(Observation(images=images, pose=np.zeros(3), t=0.0))
        # a two-sided band flags both ways: rank frames by how far outside the band they are
        scores[(group, ftype)].append(p.score if policy.band.sides == 1 else policy.band.deviation(p.t_index, p.score))
        kls[(group, ftype)].append(p.kl)
        frames[(group, ftype)].append(images)
        if side is not None:
            bins[group].append((side, p.score, p.bin_scores, p.side))
        if group == "familiar" and ftype not in examples and n > 40:
            examples[ftype] = (images, p)
        n += 1
        if on_progress:
            on_progress(n)
    arr = {k: np.array(v) for k, v in scores.items()}
    kl_arr = {k: np.array(v) for k, v in kls.items()}

    def aurocs(a: dict) -> tuple[dict, dict]:
        by_group = {g: {t: auroc(a[(g, "nominal")], a[(g, t)]) for t in TYPES} for g in GROUPS}
        pooled = {t: float(np.mean([by_group[g][t] for g in GROUPS])) for t in TYPES}
        pooled["novel_style"] = auroc(a[("familiar", "nominal")], a[("novel", "nominal")])
        return pooled, by_group

    result_auroc, by_group = aurocs(arr)
    kl_auroc, kl_by_group = aurocs(kl_arr)
    # every score calibrated beside the chosen one, on the very same frames (the measured comparison)
    alternatives = policy.calibrated_detectors()
    all_scores = {k: {name: det.scores(policy.model, np.stack(v)) for name, det in alternatives.items()}
                  for k, v in frames.items()}
    by_score = {name: dict(zip(("pooled", "by_group"), aurocs({k: a[name] for k, a in all_scores.items()})))
                for name in alternatives}
    # side bins on side-pedestrian frames the detector flags (KL above the band's steady-state bound)
    threshold = policy.band.bound(policy.band.T - 1)
    rows = [r for g in GROUPS for r in bins[g]]
    detected = [r for r in rows if r[1] > threshold]
    heaviest = [int(np.argmax(r[2])) == SIDE_BIN[r[0]] for r in detected if np.max(r[2]) > 0]
    strict = [r[3] == r[0] for r in detected]
    # recognition alone: every side-pedestrian frame, detected or not (a detector that never fires still has bins)
    heaviest_all = [int(np.argmax(r[2])) == SIDE_BIN[r[0]] for r in rows if np.max(r[2]) > 0]
    windows, flags = nominal_windows(policy, max(2, seeds // 2), policy.band.T, rig, first_seed)
    # alarms as the band was calibrated for: band.run consecutive ticks (1 for the paper's band)
    far_band = float(np.mean(policy.band.alarms(windows))) if len(windows) else float("nan")
    far = float(np.mean(sustained(flags, policy.band.run).any(1))) if len(flags) else float("nan")
    report = {
        "model": policy.name,
        "alpha": policy.band.alpha,
        "score": policy.detector_name,
        "detector": policy.detector_name,
        "first_seed": first_seed,
        "auroc": result_auroc,
        "auroc_by_group": by_group,
        **({"auroc_kl": kl_auroc, "auroc_kl_by_group": kl_by_group} if policy.detector_name != "vib_kl" else {}),
        "auroc_by_score": {name: v["pooled"] for name, v in by_score.items()},
        "auroc_by_score_group": {name: v["by_group"] for name, v in by_score.items()},
        "false_alarm_rate": far,
        "false_alarm_rate_band": far_band,
        "onset": ({"alpha": policy.onset.band.alpha, "history": policy.onset.history, "floor": policy.onset.floor}
                  if policy.onset is not None and policy.onset.band is not None else None),
        "bin_accuracy": float(np.mean(heaviest)) if heaviest else float("nan"),
        "side_accuracy": float(np.mean(strict)) if strict else float("nan"),
        "bin_accuracy_all": float(np.mean(heaviest_all)) if heaviest_all else float("nan"),
        "detected_side_frames": len(detected),
        "band": {"kind": policy.band.kind, "T": policy.band.T, "steady_bound": threshold, "run": policy.band.run},
        "n": {f"{g}/{t}": len(v) for (g, t), v in scores.items()} | {"nominal_windows": int(len(windows))},
    }
    return report, {"scores": arr, "kl": kl_arr, "examples": examples}


def write_plots(out: Path, raw: dict, report: dict) -> list[Path]:
    """ROC curves per failure type and heatmap overlays of one example per type."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..output_files import write_atomic
    from ..sim.preview import camera_strip

    out.mkdir(parents=True, exist_ok=True)
    arr = raw["scores"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), sharey=True)
    for ax, group in zip(axes, GROUPS):
        for t in TYPES:
            fpr, tpr = roc_curve(arr[(group, "nominal")], arr[(group, t)])
            ax.plot(fpr, tpr, label=f"{t} ({report['auroc_by_group'][group][t]:.2f})")
        if group == "novel":
            fpr, tpr = roc_curve(arr[("familiar", "nominal")], arr[("novel", "nominal")])
            ax.plot(fpr, tpr, "k--", label=f"novel_style ({report['auroc']['novel_style']:.2f})")
        ax.plot([0, 1], [0, 1], color="0.8", lw=0.8)
        ax.set_title(f"{report['score']} ROC — {group} styles")
        ax.set_xlabel("false positive rate")
        ax.legend(fontsize=8, loc="lower right")
    axes[0].set_ylabel("true positive rate")
    fig.tight_layout()
    paths = [out / "roc.png"]
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(paths[0], buf.getvalue())
    rows = []
    cmap = plt.get_cmap("jet")
    for t in ("nominal", *TYPES):
        if t not in raw["examples"]:
            continue
        images, p = raw["examples"][t]
        strip = camera_strip(images, 3)
        h = p.heatmap / (p.heatmap.max() + 1e-12)
        heat = (cmap(h)[..., :3] * 255).astype(np.uint8)[..., ::-1]
        heat = cv2.resize(heat, (strip.shape[1], strip.shape[0]), interpolation=cv2.INTER_LINEAR)
        blend = cv2.addWeighted(strip, 0.55, heat, 0.45, 0)
        text = f"{t}: score {p.score:.1f} (bound {p.bound:.1f}) KL {p.kl:.1f} bins {np.round(p.bin_scores, 2).tolist()} side {p.side}"
        cv2.putText(blend, text, (6, blend.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(blend, text, (6, blend.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(blend)
    if rows:
        paths.append(out / "heatmaps.png")
        write_atomic(paths[1], cv2.imencode(".png", np.concatenate(rows, axis=0))[1].tobytes())
    return paths
