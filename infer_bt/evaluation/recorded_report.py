"""The paper's detection and recognition figures on recorded data: the user's episodes and failure intervals.

A labels file marks where the policy's conditions failed, by time on the episodes' clock (`Episode.times`: an
imported bag's stamps, or 0.1 s per frame of a collection). CSV, one interval per line, a header allowed::

    start_s,end_s,bins,episode
    1712.4,1716.0,left|middle,          # bins: where in the image the trouble is (left, middle, right; or all)
    35.0,41.5,,ep_000003                # no bins: counted for detection only; episode: its file name or index

An empty ``episode`` applies the interval to every episode whose times cover it. The protocol is the paper's
(`paper_protocol`), on trajectories cut from the data: each interval gives a failure trajectory of the band's
length ``T``, starting ``lead_s`` (at most 0.8 T) before the interval (the failure's onset there) and ending at the interval's end
at the latest; the stretches of at least ``T`` frames that are ``lead_s`` clear of every interval give the normal
trajectories, ``T`` frames each. The policy is reset at each trajectory's start, as at a leg's start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..data.episodes import iter_episodes, read_manifest
from ..ood.bins import bin_masses
from ..robot import Observation
from ..specfile import SpecError, read_capped
from .paper_benchmark import ALPHAS, detection_entry, protocol_entry
from .paper_protocol import BINS, ScoredTrajectory

LEAD_S = 8.0  # the paper's trajectories: 8 s of normal driving, then the failure


@dataclass(frozen=True)
class FailureLabel:
    start_s: float
    end_s: float
    bins: tuple[bool, bool, bool] | None  # None: not marked (detection only)
    episode: str | None  # None: any episode whose times cover it
    line: int


def read_labels(path: str | Path) -> list[FailureLabel]:
    """The failure intervals of a labels file; `SpecError` at the line and field of a bad value."""
    path = Path(path)
    try:
        text = read_capped(path, 16_000_000).decode("utf-8", "replace")
    except ValueError as e:
        raise SpecError(path, None, None, str(e)) from None
    out = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line or (not out and line.lower().startswith("start_s")):
            continue
        parts = [p.strip() for p in line.split(",")] + ["", ""]
        try:
            start, end = float(parts[0]), float(parts[1])
        except ValueError:
            raise SpecError(path, n, "start_s,end_s", f"{line[:40]!r}: two times in seconds") from None
        if not (math.isfinite(start) and math.isfinite(end) and end > start):
            raise SpecError(path, n, "end_s", "times must be finite, the end after the start")
        bins = None
        if parts[2]:
            names = {b.strip().lower() for b in parts[2].split("|")}
            if names == {"all"}:
                names = set(BINS)
            if not names <= set(BINS):
                raise SpecError(path, n, "bins", f"{parts[2]!r}: left, middle, right joined by |, or all")
            bins = tuple(b in names for b in BINS)  # type: ignore[assignment]
        out.append(FailureLabel(start, end, bins, parts[3] or None, n))
    if not out:
        raise SpecError(path, None, None, "no failure intervals (lines start_s,end_s[,bins][,episode])")
    return out


def _applies(label: FailureLabel, index: int, name: str, times: np.ndarray) -> bool:
    if label.episode is not None:
        return label.episode in (str(index), name, Path(name).stem)
    return bool(len(times)) and label.start_s <= times[-1] and label.end_s >= times[0]


def cut_trajectories(times: np.ndarray, labels: list[FailureLabel], T: int, lead: int):
    """The frame ranges of one episode's trajectories: ``(failures [(start, onset, end, label)], normals [(start,
    end)])``, indices into the episode."""
    fails, busy = [], np.zeros(len(times), bool)
    for lab in labels:
        inside = np.flatnonzero((times >= lab.start_s) & (times <= lab.end_s))
        if len(inside) == 0:
            continue
        first = int(inside[0])
        start = max(0, first - lead)
        end = min(int(inside[-1]) + 1, start + T)
        fails.append((start, first - start, end, lab))
        busy[max(0, first - lead): min(len(times), int(inside[-1]) + 1 + lead)] = True
    normals = []
    k = 0
    while k < len(times):
        if busy[k]:
            k += 1
            continue
        e = k
        while e < len(times) and not busy[e]:
            e += 1
        normals += [(a, a + T) for a in range(k, e - T + 1, T)]
        k = e
    return fails, normals


def score_window(policy, images: np.ndarray, poses: np.ndarray, times: np.ndarray) -> tuple:
    """One trajectory through ``policy`` from a reset: (deviation above the band's mean ``[T]``, below it or None,
    bin masses ``[T, 3]``, the other channels' flags ``[T]``)."""
    policy.reset()
    band = policy.alarm.band
    up, mass, extra = [], [], []
    for img, pose, t in zip(images, poses, times):
        k = min(policy.t, band.T - 1)
        r = policy.step(Observation(images=img, pose=np.asarray(pose, float), t=float(t)))
        up.append((r.score - band.mu[k]) / band.mod[k])
        mass.append(bin_masses(r.heatmap))
        extra.append(bool(r.onset_flag))
    up_a = np.array(up)
    return up_a, (-up_a if band.lower_width is not None else None), np.array(mass), np.array(extra)


def recorded_report(policies: dict, data: str | Path, labels: list[FailureLabel], alphas=ALPHAS,
                    lead_s: float = LEAD_S, on_progress: Callable[[int, int], None] | None = None) -> dict:
    """The paper's figures per detector (``{name: OODAwarePolicy}``) on the episodes of ``data``: detection ROC and
    AUC over α, TPR / FPR at the calibrated α, and (for intervals with bins) recognition AUC per bin at TPR 0.9."""
    first = next(iter(policies.values()))
    if getattr(first, "goal_conditioned", False):
        raise ValueError("ood-report --data: a goal-conditioned policy needs goal views; report a policy without")
    T = first.alarm.band.T
    lead = min(int(round(lead_s * 10)), int(0.8 * T))  # at least a fifth of each failure trajectory is the failure
    manifest = read_manifest(data)
    plan = []
    used = set()
    for i, (entry, ep) in enumerate(zip(manifest["episodes"], iter_episodes(data))):
        times = ep.times()
        mine = [lab for lab in labels if _applies(lab, i, entry["file"], times)]
        fails, normals = cut_trajectories(times, mine, T, lead)
        used |= {f[3].line for f in fails}
        plan.append((ep, fails, normals))
    unused = [lab.line for lab in labels if lab.line not in used]
    total = sum(len(f) + len(n) for _, f, n in plan)
    scored: dict[str, list[ScoredTrajectory]] = {name: [] for name in policies}
    done = 0
    for ep, fails, normals in plan:
        for start, onset, end, lab in fails:
            for name, p in policies.items():
                up, low, mass, extra = score_window(p, ep.images[start:end], ep.pose[start:end], ep.times()[start:end])
                truth = np.tile(lab.bins if lab.bins is not None else (False, False, False), (end - start, 1))
                scored[name].append(ScoredTrajectory(up, mass, onset, truth, low, extra))
            done += 1
            if on_progress:
                on_progress(done, total)
        for start, end in normals:
            for name, p in policies.items():
                up, low, mass, extra = score_window(p, ep.images[start:end], ep.pose[start:end], ep.times()[start:end])
                scored[name].append(ScoredTrajectory(up, mass, None, None, low, extra))
            done += 1
            if on_progress:
                on_progress(done, total)
    n_fail = sum(len(f) for _, f, _ in plan)
    n_norm = sum(len(n) for _, _, n in plan)
    if not n_fail or not n_norm:
        raise ValueError(f"{data}: the labels give {n_fail} failure and {n_norm} normal trajectories of {T} frames; "
                         "both are needed (more data, or intervals that fall inside the episodes' times)")
    report: dict = {"data": str(data), "T": T, "lead_s": lead / 10, "failures": n_fail, "normals": n_norm,
                    "unused_labels": unused, "detectors": {}}
    marked = [lab for _, f, _ in plan for *_, lab in f if lab.bins is not None]
    for name, p in policies.items():
        trajs = scored[name]
        entry = detection_entry(p, trajs, alphas)
        if marked:  # recognition on the intervals whose bins are marked
            rec = protocol_entry(p, [t for t in trajs if t.onset is None or bool(np.any(t.truth))], alphas)
            entry.update(recognition_auc=rec["recognition_auc"], recognition=rec["recognition"])
        else:
            entry["recognition_auc"] = None
        report["detectors"][name] = entry
    return report
