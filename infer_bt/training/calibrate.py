"""Calibrating a trained policy on nominal trajectories: every detector, its conformal band, onset channel and bins.

`CalibrationConfig` is the one source of the settings (the CLI's defaults, `build-default`'s recipe and the
``calibration`` entry of band.json all come from it); `calibrate` returns a `CalibrationResult`, which writes the
model folder's band.json and arrays.

For each detector, on the same seeded 70 % of the episodes: the detector is fitted (the patch Gaussians, the
Mahalanobis mean and precision, the proximity term), its scores are chunked into windows of T ticks that each
start at a reset, and a plain and a modulated band are fitted; the plain one is kept unless the modulated band has
a lower held-out false-alarm rate without being looser on average. The onset channel (`OnsetScore`) gets its own
plain band at ``onset_alpha``; the detector then flags when either channel is outside its bound, so its nominal
false-alarm rate is at most ``alpha + onset_alpha``. The heatmap bins are fitted on the detector's heatmaps of
nominal frames. The remaining 30 % of the episodes give the held-out false-alarm rates in the report.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..data.episodes import iter_episodes, manifest_digest, read_manifest
from ..ood.alarm import Alarm, KalmanSmoother
from ..ood.band import FunctionalBand, chunk, sustained
from ..ood.bins import HeatmapBins, bin_masses
from ..ood.calibration_pass import CalibrationPass
from ..ood.change import ChangeChannel
from ..ood.detector import Detector, Evaluation
from ..ood.detectors import legacy, registry
from ..ood.onset import OnsetScore
from ..ood.patch import PatchGaussian
from ..ood.policy import OODAwarePolicy
from ..ood.proximity import ProximityNet
from ..output_files import write_atomic
from ..policy.model import VIBPolicy, to_input
from .calibration_config import CalibrationConfig
from .goal_check import chain_distances, fit_goal_check, goal_switch_ticks, with_chain_goals


@dataclass
class CalibratedDetector:
    """One detector with what turns its scores into alarms and sides."""

    name: str
    detector: Detector
    alarm: Alarm
    bins: HeatmapBins
    bands: dict[str, FunctionalBand]  # both fitted bands (plain, modulated), for the report

    def entry(self) -> dict:
        """band.json's entry for this detector (``change`` None: no change channel, even when the folder has one)."""
        return {"detector": self.detector.to_dict(None), **self.alarm.to_dict(), "bins": self.bins.to_dict()}


@dataclass
class CalibrationResult:
    config: CalibrationConfig
    detectors: dict[str, CalibratedDetector]
    default: str
    report: dict
    data: dict = field(default_factory=dict)
    goal: dict | None = None  # a goal-conditioned policy's goal check (`training.goal_check`)

    def policy(self, model: VIBPolicy, name: str | None = None) -> OODAwarePolicy:
        c = self.detectors[name or self.default]
        return OODAwarePolicy(model, c.detector, c.alarm, c.bins, detector_name=c.name)

    def band_json(self) -> dict:
        """band.json: the default detector's entries where they always were, and one complete entry per detector."""
        d = self.detectors[self.default]
        return {
            "detector": self.default,
            "score": d.detector.to_dict(None),
            "scores": {legacy(n): c.detector.to_dict(None) for n, c in self.detectors.items()},
            "band": d.alarm.band.to_dict(),
            "bands": {legacy(n): {k: b.to_dict() for k, b in c.bands.items()}
                      for n, c in self.detectors.items()},
            "bins": d.bins.to_dict(),
            "onset": d.alarm.onset.to_dict() if d.alarm.onset else None,
            "change": d.alarm.change.to_dict() if d.alarm.change else None,
            **({"smoother": d.alarm.smoother.to_dict()} if d.alarm.smoother else {}),
            **({"rise": d.alarm.rise.to_dict()} if d.alarm.rise else {}),
            "detectors": {n: c.entry() for n, c in self.detectors.items() if n != self.default},
            "calibration": self.config.to_dict(),
            "report": _finite(self.report),
            "data": self.data,
            **({"goal": _finite(self.goal)} if self.goal else {}),
        }

    def write(self, folder: str | Path) -> Path:
        """Write the arrays (patch.npz) then band.json into ``folder``, each atomically; band.json last, so it never
        names arrays that are not there yet. Returns the band.json path."""
        folder = Path(folder)
        saved: set[int] = set()
        for c in self.detectors.values():
            g = getattr(c.detector, "gaussian", None)
            if isinstance(g, PatchGaussian) and id(g) not in saved:
                g.save(folder / g.to_dict()["file"])
                saved.add(id(g))
        write_atomic(folder / "band.json", json.dumps(self.band_json(), separators=(",", ":")))
        return folder / "band.json"


def _finite(value):
    """``value`` with every NaN or infinite float replaced by None: band.json is strict JSON (a rate over no windows
    is NaN, a bound with an infinite width is infinite)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def false_alarm_rate(band: FunctionalBand, windows: np.ndarray) -> float:
    """Fraction of nominal windows with an alarm: ``band.run`` consecutive steps outside the band."""
    if len(windows) == 0:
        return float("nan")
    return float(np.mean(band.alarms(windows)))


def _silent(stage: str, i: int, n: int) -> None:
    """The progress callback when the caller gave none."""


def _split(n: int, cfg: CalibrationConfig) -> tuple[np.ndarray, np.ndarray]:
    """The seeded fit / held-out episode indices."""
    order = np.random.default_rng(cfg.seed).permutation(n)
    n_hold = int(round(n * cfg.held_out))
    return order[n_hold:], order[:n_hold]


def _kinds(cfg: CalibrationConfig, default: str, goal: bool) -> list[str]:
    """The registered kinds this calibration fits, in the registry's order: those asked for (None: all; a
    goal-conditioned policy: those that serve one), the default always."""
    known = registry()
    asked = set(cfg.detectors or ()) | {default}
    unknown = sorted(asked - set(known))
    if unknown:
        raise ValueError(f"unknown detector {', '.join(unknown)} (known: {', '.join(known)})")
    if goal:
        allowed = [k for k, c in known.items() if c.goal_policies]
        if asked - set(allowed):
            raise ValueError(f"a goal-conditioned policy is calibrated with {', '.join(allowed)} only, not "
                             f"{', '.join(sorted(asked - set(allowed)))}")
    return [k for k in known if k == default or cfg.detectors is None or k in cfg.detectors]


def calibrate(model: VIBPolicy, data: str | Path, config: CalibrationConfig | None = None,
              proximity: ProximityNet | None = None,
              on_progress: Callable[[str, int, int], None] | None = None,
              baselines: dict[str, Detector] | None = None,
              change_data: str | Path | None = None) -> CalibrationResult:
    """Fit every registered detector this model supports from one shared pass (`CalibrationPass`: each kind fits
    itself, `Detector.from_calibration`; the proximity detector only with a ``proximity`` net; the ``baselines``,
    trained already, by name), their bands, onset channels and bins, and report each band on the held-out
    episodes. ``change_data`` (None: ``data``) is where the change channel's band is fitted: the policy's own
    nominal rollouts (`collect --driver policy`), whose frames change the way the deployed robot's do."""
    cfg = config or CalibrationConfig()
    goal = getattr(model, "goal_conditioned", False)
    if goal:  # the kinds that serve a goal-conditioned policy (`Detector.goal_policies`)
        if cfg.detectors is None:
            cfg = dataclasses.replace(cfg, detectors=tuple(k for k, c in registry().items() if c.goal_policies))
        if cfg.detector == "auto":
            cfg = dataclasses.replace(cfg, detector="vib_kl")
        proximity = None
    default = cfg.detector if cfg.detector != "auto" else ("proximity" if proximity is not None else "patch")
    if default == "proximity" and proximity is None:
        raise ValueError("the proximity detector needs a proximity net")
    kinds = _kinds(cfg, default, goal)
    if not getattr(model, "has_posterior", True):  # a wrapped module without a posterior (`ModulePolicy`)
        if registry()[default].reads_kl:
            raise ValueError(f"the {default} detector scores a posterior's KL: the module has none (give "
                             "ModulePolicy a posterior)")
        kinds = [k for k in kinds if not registry()[k].reads_kl]
    torch.set_num_threads(1)
    eps = list(iter_episodes(data))
    goal_switches = None
    if goal:  # each frame with the goal a chain shows it: what the detectors read at deployment
        eps = [with_chain_goals(ep, model.cfg.advance_m) for ep in eps]
        goal_switches = [goal_switch_ticks(ep, model.cfg.advance_m) for ep in eps]
    fit_idx, hold_idx = _split(len(eps), cfg)
    progress = on_progress or _silent
    calib = CalibrationPass(model, eps, fit_idx, cfg, proximity, dict(baselines or {}), progress)
    calib.run(taps=any(registry()[k].fit_reads_taps for k in kinds))  # the same posterior either way
    for k in kinds:
        calib.fitted(k)
    if default not in calib.detectors:
        raise ValueError(f"the default detector {default} cannot be fitted here (a baseline not trained into the "
                         "folder: `infer-bt train-baseline`)")
    detectors = {k: calib.detectors[k] for k in kinds if k in calib.detectors}
    series = calib.scores
    report: dict = {"alpha": cfg.alpha, "T": cfg.T, "score": default, "detector": default}
    change, change_held = _fit_change(cfg, model, eps, fit_idx, hold_idx, report, progress,
                                      list(iter_episodes(change_data)) if change_data is not None else None)
    result: dict[str, CalibratedDetector] = {}
    for name in sorted(detectors, key=lambda n: n != default):  # the default first: its report keys are the plain ones
        try:
            result[name] = _calibrate_one(cfg, model, name, detectors[name], series, eps, fit_idx, hold_idx,
                                          report, name == default, change, change_held, progress, goal_switches)
        except ValueError as e:  # a band that could never fire: the default is refused, another one left out
            if name == default:
                raise
            report.setdefault("skipped", {})[name] = str(e)
    report["debounce"] = cfg.debounce
    goal_entry = None
    if goal:
        distances = []
        for i, ep in enumerate(eps):
            distances.append(chain_distances(model, ep, model.cfg.advance_m))
            progress("goal distances", i + 1, len(eps))
        goal_entry = fit_goal_check(distances, fit_idx, hold_idx, cfg.alpha, cfg.debounce)
        report["goal"] = goal_entry
    data_entry = {"path": str(data), "digest": manifest_digest(read_manifest(data))}
    if change_data is not None:
        data_entry |= {"change_path": str(change_data), "change_digest": manifest_digest(read_manifest(change_data))}
    return CalibrationResult(cfg, result, default, report, goal=goal_entry, data=data_entry)


def calibrate_baselines(model: VIBPolicy, data: str | Path, baselines: dict[str, Detector],
                        config: CalibrationConfig | None = None,
                        on_progress: Callable[[str, int, int], None] | None = None
                        ) -> tuple[dict[str, CalibratedDetector], dict]:
    """Only the ``baselines``' bands, onset channels and bins, on the same episode split `calibrate` uses with
    ``config`` (a model folder's own ``calibration`` entry), for adding them to a calibrated folder
    (`add_to_folder`) without refitting its other detectors. Returns (the calibrated baselines, their report
    entries)."""
    cfg = config or CalibrationConfig()
    torch.set_num_threads(1)

    progress = on_progress or _silent
    eps = list(iter_episodes(data))
    fit_idx, hold_idx = _split(len(eps), cfg)
    calib = CalibrationPass(model, eps, fit_idx, cfg, trained=dict(baselines), progress=progress)
    series = {name: det.calibration_scores(calib) for name, det in baselines.items()}
    report: dict = {}
    done = {}
    for name, det in baselines.items():
        try:
            done[name] = _calibrate_one(cfg, model, name, det, series, eps, fit_idx, hold_idx, report, False, None,
                                        None, progress)
        except ValueError as e:  # a band that could never fire is not written
            report.setdefault("skipped", {})[name] = str(e)
    return done, report


def band_choice(report: dict, name: str) -> dict:
    """A calibrated detector's band in ``report``: which was chosen (``plain`` / ``modulated``) and the held-out
    false-alarm rate of each and of the chosen one."""
    key = legacy(name)
    chosen = report[f"{key}_chosen"]
    rates = {kind: report[f"{key}_{kind}_false_alarm_rate"] for kind in ("plain", "modulated")}
    return {"chosen": chosen, "rate": rates[chosen], **rates}


def add_baselines_to_folder(folder: str | Path, data: str | Path, names: list[str],
                            on_progress: Callable[[str, int, int], None] | None = None) -> tuple[list[str], dict, Path]:
    """Calibrate the baselines ``names`` trained into a calibrated model ``folder`` on ``data``, with the folder's own
    calibration settings, and add their entries to its band.json (the other entries left as they are). Returns
    (the calibrated names, their report, the band.json path)."""
    from ..ood.baselines import load_baselines
    from ..policy.train import load_checkpoint

    folder = Path(folder)
    cal = json.loads((folder / "band.json").read_text())
    cfg = CalibrationConfig.from_dict(cal.get("calibration") or {})
    model = load_checkpoint(folder / "policy.pt")[0]
    done, report = calibrate_baselines(model, data, load_baselines(folder, names), cfg, on_progress)
    return list(done), report, add_to_folder(folder, done, report)


def add_detectors_to_folder(folder: str | Path, data: str | Path, kinds: list[str],
                            on_progress: Callable[[str, int, int], None] | None = None) -> tuple[list[str], dict, Path]:
    """Fit the detector ``kinds`` that need no net of their own (those a calibration pass fits) into a calibrated
    model ``folder`` on ``data``, with the folder's own calibration settings and episode split, and add their entries
    to its band.json, leaving every other entry as it was. Returns (the calibrated names, their report, the
    band.json path)."""
    from ..policy.train import load_checkpoint

    folder = Path(folder)
    cal = json.loads((folder / "band.json").read_text())
    cfg = CalibrationConfig.from_dict(cal.get("calibration") or {})
    model = load_checkpoint(folder / "policy.pt")[0]
    known = registry()
    unknown = [k for k in kinds if k not in known or known[k].trained]
    if unknown:
        raise ValueError(f"{unknown[0]}: not a detector calibration fits alone (train-baseline adds the trained ones)")
    torch.set_num_threads(1)
    progress = on_progress or _silent
    eps = list(iter_episodes(data))
    fit_idx, hold_idx = _split(len(eps), cfg)
    calib = CalibrationPass(model, eps, fit_idx, cfg, None, {}, progress)
    calib.run(taps=any(known[k].fit_reads_taps for k in kinds))
    report: dict = {}
    done = {}
    for k in kinds:
        det = known[k].from_calibration(calib)
        if det is None:
            raise ValueError(f"{k}: cannot be fitted from this calibration")
        done[k] = _calibrate_one(cfg, model, k, det, {k: det.calibration_scores(calib)}, eps, fit_idx, hold_idx,
                                 report, False, None, None, progress)
    return list(done), report, add_to_folder(folder, done, report)


def add_to_folder(folder: str | Path, calibrated: dict[str, CalibratedDetector], report: dict) -> Path:
    """Add (or replace) these detectors' entries in ``folder``'s band.json, leaving every other entry as it was;
    written atomically. Returns the band.json path."""
    path = Path(folder) / "band.json"
    cal = json.loads(path.read_text())
    for name, c in calibrated.items():
        key = legacy(name)
        cal.setdefault("scores", {})[key] = c.detector.to_dict(None)
        cal.setdefault("bands", {})[key] = {k: b.to_dict() for k, b in c.bands.items()}
        if name != cal.get("detector"):
            cal.setdefault("detectors", {})[name] = c.entry()
    cal.setdefault("report", {}).update(_finite({k: v for k, v in report.items() if not k.startswith("n_")}))
    write_atomic(path, json.dumps(cal, separators=(",", ":")))
    return path


def record_tree_parameters(folder: str | Path, params: dict[str, dict], tuned_on: str) -> Path:
    """Record tree parameters tuned per detector (``tree_parameters``, name → {n_consecutive}) and what they were
    tuned on (``tree_parameters_tuned_on``) in ``folder``'s band.json, leaving every other entry as it was; written
    atomically. Returns the band.json path."""
    path = Path(folder) / "band.json"
    cal = json.loads(path.read_text())
    tuned = cal.setdefault("tree_parameters", {})
    for name, p in params.items():
        tuned[name] = {**tuned.get(name, {}), **p}
    cal["tree_parameters_tuned_on"] = tuned_on
    write_atomic(path, json.dumps(cal, separators=(",", ":")))
    return path


def _calibrate_one(cfg: CalibrationConfig, model: VIBPolicy, name: str, det: Detector, series: dict, eps: list,
                   fit_idx, hold_idx, report: dict, is_default: bool, change: ChangeChannel | None,
                   change_held: np.ndarray | None, progress: Callable[[str, int, int], None],
                   restarts: list[np.ndarray] | None = None) -> CalibratedDetector:
    """One detector's bands (plain and modulated; the chosen one), onset channel, change channel and bins, from its
    per-episode scores ``series[name]``; its held-out rates go into ``report``. ``restarts``: `_fit_onset`'s."""
    rule = det.deployed_rule()
    if rule is not None:
        return _calibrate_rule(cfg, name, det, rule, series[name], fit_idx, hold_idx, report)
    smoother = None
    raw = series[name]
    ratio = det.calibration_smoothing(cfg)
    if ratio is not None:
        smoother = KalmanSmoother.fit([raw[i] for i in fit_idx], ratio)
    sides = cfg.vib_kl_sides if det.two_sided else 1
    fit_w = chunk([raw[i] for i in fit_idx], cfg.T)
    hold_w = chunk([raw[i] for i in hold_idx], cfg.T)
    if smoother is not None:  # smoothed window by window from a reset, as deployed
        fit_w = np.array([smoother.series(w) for w in fit_w]).reshape(fit_w.shape)
        hold_w = np.array([smoother.series(w) for w in hold_w]).reshape(hold_w.shape)
    report["n_fit_windows"], report["n_heldout_windows"] = len(fit_w), len(hold_w)
    key = legacy(name)
    fitted = {}
    for kind in ("plain", "modulated"):
        band = FunctionalBand.fit(fit_w, cfg.alpha, modulated=(kind == "modulated"),
                                  rng=np.random.default_rng(cfg.seed), run=cfg.debounce, sides=sides)
        if not band.finite or (band.lower_width is not None and not math.isfinite(band.lower_width)):
            raise ValueError(f"{name}: {band.n_w} calibration windows of {cfg.T} ticks cannot give a finite band at "
                             f"alpha {cfg.alpha:g} (it could never fire); calibrate on more data, with a shorter "
                             "--chunk or a larger --alpha")
        fitted[kind] = band
        report[f"{key}_{kind}_false_alarm_rate"] = false_alarm_rate(band, hold_w)
        report[f"{key}_{kind}_mean_bound"] = float(band.bounds().mean())
    pick = "modulated" if (report[f"{key}_modulated_false_alarm_rate"] < report[f"{key}_plain_false_alarm_rate"]
                           and report[f"{key}_modulated_mean_bound"] <= report[f"{key}_plain_mean_bound"]) else "plain"
    report[f"{key}_chosen"] = pick
    all_s = np.concatenate(raw)
    report[f"{key}_nominal"] = {"mean": float(all_s.mean()), "p95": float(np.quantile(all_s, 0.95))}
    source = cfg.onset_source if cfg.onset_source in det.onset_sources else "score"
    onset = _fit_onset(cfg, name, source, series, fit_idx, hold_idx, report if is_default else None,
                       fitted[pick], smoother, change_held, restarts=restarts)
    # each detector its own channel (it keeps the previous frame); the paper's chain stays as published
    own = ChangeChannel.from_dict(change.to_dict()) if change is not None and det.change_channel else None
    alarm = Alarm(fitted[pick], onset, smoother, own)
    bins = _fit_bins(model, det, [eps[i].images for i in fit_idx], cfg.heatmap_every,
                     lambda j, n: progress(f"heatmaps {name}", j, n))
    return CalibratedDetector(name, det, alarm, bins, fitted)

def _calibrate_rule(cfg: CalibrationConfig, name: str, det: Detector, rule, raw: list[np.ndarray], fit_idx,
                    hold_idx, report: dict) -> CalibratedDetector:
    """A detector with a fixed deployed rule (`Detector.deployed_rule`): its alarm is the rule (filter, rise,
    threshold; no onset or change channel) and its bins are the rule's. A band is fitted on the rule's statistic
    (each window filtered and differenced from a reset, as deployed) for the offline protocol's ROC across α. The
    report gives the held-out false-alarm rates of the rule (any tick of a window over its threshold) and of that
    band."""
    from ..ood.authors import rise_series

    smoother, rise, bins = rule
    if cfg.T < rise.window:
        raise ValueError(f"{name}: its rule reads a window of {rise.window} ticks, longer than the calibration's "
                         f"windows of {cfg.T} (--chunk)")

    def statistic(windows: np.ndarray) -> np.ndarray:
        return np.array([rise_series(smoother.series(w), rise.window) for w in windows]).reshape(windows.shape)

    fit_w = statistic(chunk([raw[i] for i in fit_idx], cfg.T))
    hold_w = statistic(chunk([raw[i] for i in hold_idx], cfg.T))
    key = legacy(name)
    band = FunctionalBand.fit(fit_w, cfg.alpha, rng=np.random.default_rng(cfg.seed), run=cfg.debounce)
    if not band.finite:
        raise ValueError(f"{name}: {band.n_w} calibration windows of {cfg.T} ticks cannot give a finite band at "
                         f"alpha {cfg.alpha:g}; calibrate on more data, with a shorter --chunk or a larger --alpha")
    report[f"{key}_plain_false_alarm_rate"] = report[f"{key}_modulated_false_alarm_rate"] = \
        false_alarm_rate(band, hold_w)
    report[f"{key}_chosen"] = "plain"
    report[f"{key}_rule_false_alarm_rate"] = float(np.mean((hold_w > rise.threshold).any(1))) if len(hold_w) else \
        float("nan")
    all_s = np.concatenate(raw)
    report[f"{key}_nominal"] = {"mean": float(all_s.mean()), "p95": float(np.quantile(all_s, 0.95))}
    return CalibratedDetector(name, det, Alarm(band, None, smoother, None, rise), bins, {"plain": band})


def _fit_change(cfg: CalibrationConfig, model: VIBPolicy, eps: list, fit_idx, hold_idx, report: dict,
                progress: Callable[[str, int, int], None],
                rollouts: list | None = None) -> tuple[ChangeChannel | None, np.ndarray | None]:
    """The change channel (None when ``change_alpha`` is 0), its band fitted on the fit episodes' windows (each from
    a reset, as deployed) — of ``rollouts`` when given (their own seeded split), else of ``eps`` — and its held flags
    on ``eps``' held-out windows ``[W, T]`` (for the detector's false-alarm rate); ``report`` gets the held-out rates."""
    if cfg.change_alpha <= 0:
        return None, None
    channel = ChangeChannel(hold=cfg.change_hold)
    channel.focal_px = float(model.cfg.rig().focal) / channel.downsample

    def windows_of(episodes: list, idx, stage: str) -> np.ndarray:
        rows = []
        for j, i in enumerate(idx):
            ep = episodes[i]
            rows += [channel.series(ep.images[s : s + cfg.T, ..., :3], ep.pose[s : s + cfg.T, 2])
                     for s in range(0, len(ep) - cfg.T + 1, cfg.T)]
            progress(stage, j + 1, len(idx))
        return np.array(rows).reshape(len(rows), cfg.T)

    if rollouts is not None:
        r_fit, r_hold = _split(len(rollouts), cfg)
        fit = windows_of(rollouts, r_fit, "change (rollouts, fit)")
    else:
        fit = windows_of(eps, fit_idx, "change (fit)")
    channel.band = FunctionalBand.fit(fit, cfg.change_alpha, rng=np.random.default_rng(cfg.seed), run=1)
    if not channel.band.finite:  # too few windows for its alpha: a band that could never fire is not written
        report["change_skipped"] = f"{len(fit)} windows cannot give a finite band at alpha {cfg.change_alpha:g}"
        return None, None
    if rollouts is not None:
        r_above = windows_of(rollouts, r_hold, "change (rollouts, held out)") > channel.band.bounds()[None]
        report["change_rollout_false_alarm_rate"] = float(r_above.any(1).mean()) if len(r_above) else float("nan")
    hold = windows_of(eps, hold_idx, "change (held out)")
    above = hold > channel.band.bounds()[None]
    held = np.zeros_like(above)
    for t in range(cfg.T):  # held for `hold` ticks from each tick above the bound
        held[:, t] = above[:, max(0, t - cfg.change_hold + 1): t + 1].any(1)
    report["change_alpha"] = cfg.change_alpha
    report["change_false_alarm_rate"] = float(above.any(1).mean()) if len(above) else float("nan")
    return channel, held


def _fit_onset(cfg: CalibrationConfig, name: str, source: str, series: dict, fit_idx, hold_idx, report: dict | None,
               band: FunctionalBand, smoother: KalmanSmoother | None,
               change_held: np.ndarray | None = None, restarts: list[np.ndarray] | None = None) -> OnsetScore | None:
    """The onset channel of detector ``name`` (None when ``onset_alpha`` is 0); ``report`` gets its held-out rates
    (the default detector's only; the detector's false-alarm rate counts the change channel's ``change_held``
    flags too). ``source``: what the channel reads (``score``, or ``patch``: the appearance part of a fused score).
    ``restarts``: per episode, the ticks where a goal-conditioned policy's goal switched."""
    if cfg.onset_alpha <= 0:
        return None
    raw = series["patch" if source == "patch" else name]
    fit_w, hold_w = (chunk([raw[i] for i in idx], cfg.T) for idx in (fit_idx, hold_idx))
    if smoother is not None and source == "score":  # the channel reads the smoothed score, from each reset
        fit_w, hold_w = (np.array([smoother.series(w) for w in wins]).reshape(wins.shape) for wins in (fit_w, hold_w))
        floor = float(np.quantile(fit_w, 0.25))
    else:
        floor = float(np.quantile(np.concatenate([raw[i] for i in fit_idx]), 0.25))
    onset = OnsetScore(cfg.onset_history, max(floor, 1e-6), source=source)
    if restarts is not None:  # the level restarts at each goal switch, as the step restarts it
        marks = {k: chunk([restarts[i].astype(float) for i in idx], cfg.T) > 0.5
                 for k, idx in (("fit", fit_idx), ("hold", hold_idx))}
        ratios = {k: np.array([onset.series(w, m) for w, m in zip(wins, marks[k])]).reshape(len(wins), cfg.T)
                  for k, wins in (("fit", fit_w), ("hold", hold_w))}
    else:
        ratios = {k: np.array([onset.series(w) for w in wins]).reshape(len(wins), cfg.T)
                  for k, wins in (("fit", fit_w), ("hold", hold_w))}
    onset.band = FunctionalBand.fit(ratios["fit"], cfg.onset_alpha, rng=np.random.default_rng(cfg.seed), run=cfg.debounce)
    if not onset.band.finite:  # too few windows for its alpha: a band that could never fire is not written
        if report is not None:
            report["onset_skipped"] = f"{len(ratios['fit'])} windows cannot give a finite band at alpha {cfg.onset_alpha:g}"
        return None
    if report is not None:
        report["onset_alpha"] = cfg.onset_alpha
        report["onset_false_alarm_rate"] = false_alarm_rate(onset.band, ratios["hold"])
        scored = chunk([series[name][i] for i in hold_idx], cfg.T)
        if smoother is not None:
            scored = np.array([smoother.series(w) for w in scored]).reshape(scored.shape)
        either = band.outside(scored) | (ratios["hold"] > onset.band.bounds()[None])
        if change_held is not None and change_held.shape == either.shape:
            either = either | change_held
        report["detector_false_alarm_rate"] = (float(sustained(either, cfg.debounce).any(1).mean()) if len(hold_w)
                                               else float("nan"))
    return onset


def _fit_bins(model: VIBPolicy, detector: Detector, episodes: list[np.ndarray], every: int,
              progress: Callable[[int, int], None]) -> HeatmapBins:
    """Bin thresholds from the detector's heatmaps of every ``every``-th nominal fit frame.

    Distance maps are scored by level against a high nominal quantile (0.99: more detected side-pedestrian frames
    get their side right than at 0.90-0.95, docs/results.md); Grad-CAM maps by mass share (or Otsu share)."""
    masses = []
    for j, images in enumerate(episodes):
        for img in images[::every]:
            fwd = detector.encode(model, to_input(img)[None])
            ev: Evaluation = detector.evaluate(fwd, model)
            masses.append(ev.bin_masses if detector.bins_measure == "otsu" else bin_masses(ev.heatmap))
        progress(j + 1, len(episodes))
    if detector.bins_measure == "level":
        return HeatmapBins.fit(np.array(masses), quantile=0.99, measure="level")
    return HeatmapBins.fit(np.array(masses), measure=detector.bins_measure)
