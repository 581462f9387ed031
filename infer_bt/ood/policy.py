"""`OODAwarePolicy`: one forward per tick gives the action, the KL, the detector's score and its heatmap.

The step is the same for every detector (`ood.detector`): the policy's forward with the taps the detector asks
for, the action decoded from the posterior mean, `Detector.evaluate`, then the `Alarm` (band + onset channel) and
the heatmap bins. A Grad-CAM detector adds one autograd.grad to the retained feature map; the patch and proximity
detectors' heatmaps are per-cell maps of the same pass, so no backward is run.
"""

from __future__ import annotations

import contextlib
import copy
import math
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from ..policy.gnm import with_goal
from ..policy.goal_chain import GoalChain
from ..policy.model import VIBPolicy, to_input
from ..policy.train import load_checkpoint
from ..robot import Observation, RangeScan
from .alarm import Alarm
from .band import FunctionalBand
from .bins import HeatmapBins, side_of
from .detector import ACTION, Detector, load_detector, posterior_kl
from .detectors import canonical
from .model_folder import detector_entry, policy_folder, read_calibration
from .onset import OnsetScore
from .perception import Perception
from .proximity_ranges import ProximityRanges


def one_blas_thread() -> None:
    """Limit numpy's BLAS to one thread for the whole process (idempotent).

    The step's numpy matmuls are tiny, and OpenBLAS's own thread pool spins against torch's for the same cores: a
    scenario run took 7.3 s with both pools on this 2-core machine, 3.7 s with one BLAS thread (the same track).
    """
    global _BLAS_LIMITED
    if not _BLAS_LIMITED:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1, user_api="blas")  # stays in force: the object is not used as a context manager
        _BLAS_LIMITED = True


_BLAS_LIMITED = False


class OODAwarePolicy:
    """A trained VIB policy with a detector, the alarm that turns its scores into flags, and the heatmap bins.

    Building one holds numpy's BLAS to one thread for the process (`one_blas_thread`).
    """

    def __init__(self, model: VIBPolicy, detector: Detector, alarm: Alarm, bins: HeatmapBins, name: str = "custom",
                 detector_name: str | None = None):
        self.model = model.eval()
        one_blas_thread()
        self.detector = detector
        self.alarm = alarm
        self.bins = bins
        self.name = name
        self.detector_name = detector_name or detector.kind
        self.folder: Path | None = None  # where it was loaded from (None when built in memory)
        self.state: torch.Tensor | None = None
        self.t = 0
        self._ranges: ProximityRanges | None | bool = False  # False: not looked for yet
        self.goal_chain: GoalChain | None = None  # a goal-conditioned policy's route (`set_goal_chain`)
        self._next_goal: tuple | None = None  # ((chain views, index), the next goal's features)
        self.goal_bound_m: float | None = None  # the goal check's bound (band.json's ``goal`` entry)
        # whether the goal check alone makes a tick OOD (a mission's ``detection.goal_check: detect``); by default it
        # gives the reason and picks the look-about inside a recovery, and only the detector's score detects
        self.goal_check_detects = False
        self._goal_key: tuple | None = None  # (chain views, index) of the goal the last step read
        for p in self.model.parameters():
            p.requires_grad_(False)  # only the feature map needs a gradient

    @property
    def band(self) -> FunctionalBand:
        return self.alarm.band

    @property
    def onset(self) -> OnsetScore | None:
        return self.alarm.onset

    @staticmethod
    def load(name_or_dir: str | Path = "default", detector: str | None = None) -> "OODAwarePolicy":
        """Load ``default`` (shipped in package data) or a folder holding ``policy.pt`` and ``band.json``, with the
        folder's default detector or the calibrated ``detector`` named (`calibrated_names` lists them)."""
        folder = policy_folder(name_or_dir)
        model, _ = load_checkpoint(folder / "policy.pt")
        cal = read_calibration(folder)  # checked for sense: a band that cannot fire is never run
        entry = detector_entry(cal, detector, folder)
        policy = OODAwarePolicy(model, load_detector(entry["detector"], folder), Alarm.from_dict(entry),
                                HeatmapBins.from_dict(entry["bins"]), str(name_or_dir), entry["name"])
        policy.folder = folder
        if cal.get("goal"):
            policy.goal_bound_m = float(cal["goal"]["bound_m"])
        return policy

    @staticmethod
    def from_module(module, taps: list[str] | None = None, preprocess=None, calibration: str | Path | None = None,
                    detector: str | None = None, **adapter) -> "OODAwarePolicy":
        """Any torch policy behind these detectors: ``module`` wrapped (`policy.module_adapter.ModulePolicy`, with
        its ``taps``, ``preprocess`` and the ``adapter`` arguments: ``action``, ``posterior``, ``rig``; or a
        `ModulePolicy` already), with the detector a calibration of it gives: the folder ``calibration`` holding
        its band.json (``CalibrationResult.write`` of ``training.calibrate.calibrate(ModulePolicy(...), DATA)``),
        its default detector or the one named."""
        from ..policy.module_adapter import ModulePolicy

        model = module if isinstance(module, ModulePolicy) else ModulePolicy(module, list(taps or []), preprocess,
                                                                              **adapter)
        if calibration is None:
            raise ValueError("from_module needs the calibration folder of the wrapped module (its band.json)")
        folder = Path(calibration)
        cal = read_calibration(folder)
        entry = detector_entry(cal, detector, folder)
        policy = OODAwarePolicy(model, load_detector(entry["detector"], folder), Alarm.from_dict(entry),  # type: ignore[arg-type]
                                HeatmapBins.from_dict(entry["bins"]), "module", entry["name"])
        policy.folder = folder
        return policy

    @property
    def goal_conditioned(self) -> bool:
        return bool(getattr(self.model, "goal_conditioned", False))

    def set_goal_chain(self, chain: GoalChain | None) -> None:
        """The goal views to steer by (a goal-conditioned policy; the runner sets one per leg)."""
        self.goal_chain = chain
        self._next_goal = None

    def follow_goal_views(self, images: np.ndarray, s: np.ndarray) -> GoalChain:
        """Steer by these goal views (taken at route progress ``s``): a `GoalChain` that moves on at the model's
        ``advance_m``; returns it."""
        chain = GoalChain(images, s, self.model.cfg.advance_m)
        self.set_goal_chain(chain)
        return chain

    def _next_goal_distance(self, fm: torch.Tensor, chain: GoalChain, state: torch.Tensor | None) -> float | None:
        """The distance head on the chain's next goal, from this tick's view features (the first half of the fused
        map ``fm``) and that goal's features, computed once per goal; None at the chain's end."""
        nxt = chain.next
        if nxt is None:
            return None
        key = chain.key
        enc = self.model.encoder
        with torch.no_grad():
            if self._next_goal is None or self._next_goal[0] != key:
                self._next_goal = (key, enc.features(to_input(nxt)[None]))
            view = fm.detach()[:, :, : fm.shape[2] // 2]
            mu, _ = self.model.bottleneck(enc.fuse(view, self._next_goal[1]))
            return self.model.distance_m(self.model.decode(mu[:, None], state)[0])

    def calibrated_detectors(self) -> dict[str, Detector]:
        """Every detector fitted with this model (from its band.json; bands or not), the one in use included."""
        cal = read_calibration(self.folder) if self.folder else {}
        found = {canonical(name): self.detector if canonical(name) == self.detector_name
                 else load_detector(d, self.folder) for name, d in cal.get("scores", {}).items()}
        return found or {self.detector_name: self.detector}

    def range_scan(self, obs: Observation) -> RangeScan | None:
        """The free space the cameras show (`ProximityRanges`: the folder's free-space net, else its proximity net),
        for the tree's guard; None when the model folder has neither. The net is loaded at the first call."""
        ranges = self._range_net()
        return ranges.scan(obs.images) if ranges is not None else None

    def _range_net(self) -> ProximityRanges | None:
        """The folder's range net (`range_scan`), loaded at the first call."""
        if self._ranges is False:
            self._ranges = (ProximityRanges.from_folder(self.folder, self.model.cfg.rig().column_angles(),
                                                        self.model.cfg.cameras)
                            if self.folder is not None else None)
        return self._ranges if isinstance(self._ranges, ProximityRanges) else None

    def reset(self) -> None:
        """Reset the recurrent state, the band's time index and the alarm's recent level (leg start, end of
        recovery)."""
        self.state = None
        self.t = 0
        self.alarm.reset()
        self._goal_key = None

    def step(self, obs: Observation) -> Perception:
        """The policy's forward with the taps the detector asks for, the action, the detector's reading, the alarm;
        a goal-conditioned policy's input is each view with the chain's current goal, and the chain moves on by its
        distance head (`GoalChain.update`)."""
        images, switched = self.step_input(obs)
        fwd = self.detector.encode(self.model, to_input(images)[None])  # [1, 3, 3 (6 with a goal), H, W]
        previous = self.state
        with torch.no_grad():
            act, state = self.model.decode(fwd.mu.detach()[:, None], self.state)
        return self.step_output(obs, fwd, act, state, previous, switched)

    def step_input(self, obs: Observation) -> tuple[np.ndarray, bool]:
        """The images the forward reads for this observation (uint8 ``[3, H, W, 3 (6 with a goal)]``), and
        whether the goal switched since the last step (a goal-conditioned policy; the goal's key is kept)."""
        images = obs.images
        chain = self.goal_chain
        switched = False
        if self.goal_conditioned:
            if chain is None:
                raise RuntimeError("a goal-conditioned policy needs goal views: set_goal_chain() first")
            images = with_goal(obs.images, chain.current)
            key = chain.key
            switched, self._goal_key = self._goal_key is not None and key != self._goal_key, key
        return images, switched

    def step_output(self, obs: Observation, fwd, act: torch.Tensor, state: torch.Tensor | None,
                    previous: torch.Tensor | None, switched: bool, ev=None) -> Perception:
        """The rest of `step` from its forward ``fwd`` (one frame) and the decoded action ``act [1, 1, 2]`` with the
        new recurrent ``state`` (``previous`` the one it was decoded from): the goal chain, the detector's reading
        (``ev``, when the batched step evaluated it already), the alarm and the bins. Shared with the batched step
        (`ood.batched_step`)."""
        self.state = state
        chain = self.goal_chain
        goal_d = goal_index = since = stall_m = None
        stalled = False
        if chain is not None and self.goal_conditioned:
            here, goal_index = self.model.distance_m(act), chain.index
            # the next goal's distance too, for a chain the robot has got ahead of
            next_d = self._next_goal_distance(fwd.fm, chain, previous)
            chain.update(here, next_d, obs.pose)
            # the goal check reads the nearer of the two: one goal view the head misreads (a box close beside its
            # pose) does not make the route unreachable; an infeasible goal ends the chain, so it is read alone
            goal_d = here if next_d is None else min(here, next_d)
            since, stall_m, stalled = chain.since_moved_m, chain.stall_m, chain.stalled
        if ev is None:
            if ACTION in self.detector.needs:
                fwd.extra["action"] = act[:, 0]
            ev = self.detector.evaluate(fwd, self.model)
        return self.perception(obs, fwd, act, ev, switched, goal_d, goal_index, since, stall_m, stalled)

    def perception(self, obs: Observation, fwd, act: torch.Tensor, ev, switched: bool, goal_d=None, goal_index=None,
                   since=None, stall_m=None, stalled: bool = False) -> Perception:
        """The step's tail from the detector's `Evaluation` ``ev``: the KL, the alarm, the bins, the `Perception`."""
        kl = ev.kl if ev.kl is not None else float(posterior_kl(fwd)[0])
        a = act.numpy()[0, 0]
        v = float(a[0]) * self.model.cfg.v_scale
        w = float(a[1]) * self.model.cfg.omega_scale
        t = self.t
        self.t += 1
        if switched and self.alarm.onset is not None:
            # the score's level moves with the goal: a new goal restarts the onset channel's recent level (as
            # calibration restarts it at each goal switch), so a goal switch is not read as a sudden onset
            self.alarm.onset.reset()
        r = self.alarm.update(t, ev.score, ev.onset_input, obs.images, float(obs.pose[2]))
        scores, bin_ood, side = self.bins.classify_masses(ev.bin_masses)
        c = r.change
        if c is not None and c.held:
            bin_ood = np.asarray(bin_ood, bool) | np.asarray(c.bins, bool)
            side = side_of(bin_ood)
        far = goal_d is not None and self.goal_bound_m is not None and goal_d > self.goal_bound_m
        # a far reading alone holds a recovery (`Perceive`) but starts none, unless the mission says so; a stall does
        ood = bool(r.ood or (far and self.goal_check_detects) or stalled)
        return Perception((v, w), kl, r.score, r.bound, ood, ev.heatmap, scores, bin_ood, side, t,
                          r.onset, r.onset_bound, r.onset_level, r.onset_input,
                          r.lower if math.isfinite(r.lower) else None,
                          c.score if c is not None else None, c.bound if c is not None else None,
                          bool(c is not None and c.held), goal_d, self.goal_bound_m if goal_d is not None else None,
                          goal_index, since, stall_m, r.base)

    def fork(self) -> "OODAwarePolicy":
        """Another stepper of the same model and detector, with its own state: recurrent state, step count, alarm
        (band, onset and change channels, smoother) and goal chain. What each of a lockstep batch's runs steps
        (`ood.batched_step`); the nets and the detector's arrays are shared, not copied."""
        self._range_net()  # loaded once here, so that every fork shares the one net
        other = OODAwarePolicy.__new__(OODAwarePolicy)
        other.__dict__.update(self.__dict__)
        other.alarm = copy.deepcopy(self.alarm)
        other.state, other.t, other._goal_key, other.goal_chain, other._next_goal = None, 0, None, None, None
        other.goal_check_detects = False
        return other


_SHARED: dict[tuple[str, str | None], OODAwarePolicy] = {}


def shared_policy(name: str, detector: str | None = None) -> OODAwarePolicy:
    """This process's one `OODAwarePolicy` for ``name`` (a shipped name or a model folder) with ``detector`` (None:
    the folder's default): loaded at the first call and the same object after that — what a worker process keeps
    for all its jobs. Every run resets it first, so runs in any order give the same results."""
    if (name, detector) not in _SHARED:
        _SHARED[(name, detector)] = OODAwarePolicy.load(name, detector)
    return _SHARED[(name, detector)]


@contextlib.contextmanager
def sharing(policies: dict) -> Iterator[None]:
    """Within the block, `shared_policy` answers these already-loaded policies, keyed by name or by (name,
    detector) (a caller's own objects, for the jobs that run in this process); afterwards the process's cache is
    as it was."""
    keyed = {(k if isinstance(k, tuple) else (k, None)): v for k, v in policies.items()}
    saved = {k: _SHARED[k] for k in keyed if k in _SHARED}
    _SHARED.update(keyed)
    try:
        yield
    finally:
        for k in keyed:
            _SHARED.pop(k, None)
        _SHARED.update(saved)
