"""The detector interface preserves what the detectors computed before it existed.

``fixtures/detector_reference.npz`` holds 250 frames (4 calibration episodes of 60 ticks from seed 0, then 10 black
frames) and what the shipped model's detectors made of them, written by the code before the detector interface
(commit "Detector reference fixture"): each detector stepped tick by tick (a reset at each episode start, the
shipped onset channel), and every detector's batch scores. The refactor must give the same numbers, bit for bit
or within 1e-5 where summation order changed (heatmaps: within 1e-5 of their scale), and the same OOD flags and
bins exactly.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from infer_bt.ood.alarm import Alarm
from infer_bt.ood.band import FunctionalBand
from infer_bt.ood.policy import OODAwarePolicy
from infer_bt.robot import Observation

REF = Path(__file__).parent / "fixtures" / "detector_reference.npz"
BANDS = Path(__file__).parent / "fixtures" / "detector_reference_bands.json"
OLD_NAMES = {"proximity": "proximity", "kl": "vib_kl", "mahalanobis": "mahalanobis", "patch": "patch"}


@pytest.fixture(scope="module")
def ref():
    with np.load(REF) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def shipped():
    return OODAwarePolicy.load("default")


def _stepper(shipped: OODAwarePolicy, old: str) -> OODAwarePolicy:
    """The shipped policy with the detector the fixture stepped under the name ``old`` (its plain band, the
    shipped onset channel and bins, as the fixture's script combined them)."""
    fresh = OODAwarePolicy.load("default")
    if old == "proximity":
        return fresh
    bands = json.loads(BANDS.read_text())  # the plain bands band.json held when the fixture was written
    det = fresh.calibrated_detectors()[OLD_NAMES[old]]
    return OODAwarePolicy(fresh.model, det, Alarm(FunctionalBand.from_dict(bands[old]), fresh.onset), fresh.bins)


@pytest.mark.parametrize("old", ["proximity", "kl", "mahalanobis", "patch"])
def test_each_detector_steps_as_before(ref, shipped, old):
    policy = _stepper(shipped, old)
    frames, starts, proj = ref["frames"], set(ref["starts"].tolist()), ref["projections"]
    got = {k: [] for k in ("action", "kl", "score", "bound", "ood", "bin_scores", "bin_ood", "onset", "onset_input", "heat_proj")}
    full = []
    for i, img in enumerate(frames):
        if i in starts:
            policy.reset()
        r = policy.step(Observation(images=img, pose=np.zeros(3), t=0.0))
        for k in ("action", "kl", "score", "bound", "ood", "bin_scores", "bin_ood", "onset", "onset_input"):
            got[k].append(getattr(r, k))
        got["heat_proj"].append(proj @ r.heatmap.ravel())
        if i % 25 == 0:
            full.append(r.heatmap)
    assert len(frames) >= 240
    np.testing.assert_array_equal(np.array(got["ood"]), ref[f"{old}_ood"].astype(bool))
    np.testing.assert_array_equal(np.array(got["bin_ood"]), ref[f"{old}_bin_ood"])
    for k in ("action", "score", "bound", "onset", "onset_input", "bin_scores", "kl"):
        np.testing.assert_allclose(np.array(got[k], float), ref[f"{old}_{k}"], rtol=1e-5, atol=1e-6, err_msg=k)
    # heatmaps: within 1e-5 of the map's scale. A cell's excess is a distance of 80-300 less the dimension (80), so
    # one float32 rounding step in the features (the compiled ELU's ulp) moves a cell near zero by ~1e-5 of the scale
    for key, value in (("heat_proj", np.array(got["heat_proj"])), ("heatmaps", np.stack(full))):
        expected = ref[f"{old}_{key}"]
        np.testing.assert_allclose(value, expected, rtol=1e-5, atol=1e-5 * float(np.abs(expected).max()), err_msg=key)


def test_batch_scores_are_as_before(ref, shipped):
    for name, det in shipped.calibrated_detectors().items():
        old = next((o for o, n in OLD_NAMES.items() if n == name), None)
        if old is None:  # a detector added after the fixture (the paper's baselines): nothing to compare with
            continue
        np.testing.assert_allclose(det.scores(shipped.model, ref["frames"]), ref[f"batch_{old}"], rtol=1e-5, atol=1e-5,
                                   err_msg=name)


def test_a_model_folder_written_before_the_interface_still_loads(tmp_path, ref, shipped):
    """band.json without the keys the interface added (``detector``, ``detectors``, ``calibration``) and with the
    paper's KL under its old name loads its default detector and steps as the shipped folder does."""
    import shutil

    for f in ("policy.pt", "proximity.pt", "patch.npz"):
        shutil.copyfile(shipped.folder / f, tmp_path / f)
    cal = json.loads((shipped.folder / "band.json").read_text())
    old = {k: v for k, v in cal.items() if k not in ("detector", "detectors", "calibration")}
    before = ("kl", "mahalanobis", "patch", "proximity")  # what folders held before the interface (no baselines)
    old["scores"] = {k: v for k, v in old["scores"].items() if k in before}
    old["bands"] = {**{k: v for k, v in old["bands"].items() if k in before},
                    "kl": {"plain": json.loads(BANDS.read_text())["kl"]}}
    (tmp_path / "band.json").write_text(json.dumps(old))
    policy = OODAwarePolicy.load(tmp_path)
    assert policy.detector_name == "proximity" and set(policy.calibrated_detectors()) == {"vib_kl", "mahalanobis", "patch", "proximity"}
    obs = Observation(images=ref["frames"][0], pose=np.zeros(3), t=0.0)
    shipped.reset()
    assert policy.step(obs).score == shipped.step(obs).score
    with pytest.raises(ValueError, match="no calibrated detector 'vib_kl'"):
        OODAwarePolicy.load(tmp_path, "vib_kl")  # only the default drives a run from an old folder
