"""A detector from outside the package: one module and its registration, no other edit. `infer-bt calibrate` fits
it beside the shipped ones, `infer-bt detectors` lists it, and a mission runs with it."""

import importlib
import json
import sys

import pytest

MODULE = '''
"""An outside detector: how far a frame's mean brightness is from the nominal frames' (a stand-in for a user's own)."""

import numpy as np

from infer_bt.ood.bins import bin_masses
from infer_bt.ood.detector import IMAGES, POSTERIOR, Detector, Evaluation, register


@register
class BrightnessDetector(Detector):
    kind = "brightness"
    help = "distance of the mean brightness from the nominal frames' (an outside detector)"
    needs = frozenset({POSTERIOR, IMAGES})
    bins_measure = "level"

    def __init__(self, mean, std):
        self.mean, self.std = float(mean), float(std)

    @classmethod
    def from_calibration(cls, calib):
        b = np.concatenate([cls.brightness(calib.episodes[i].images) for i in calib.fit_idx])
        return cls(b.mean(), max(b.std(), 1e-3))

    @staticmethod
    def brightness(images):
        return np.asarray(images, np.float32).reshape(len(images), -1).mean(1) / 255.0

    def scores(self, model, images, batch=256):
        return (np.abs(self.brightness(images) - self.mean) / self.std).astype(np.float32)

    def evaluate(self, fwd, model):
        x = fwd.x[0].numpy()  # [3 cams, 3, H, W]
        heat = np.abs(np.concatenate(list(x.mean(1)), axis=1) - self.mean) / self.std
        return Evaluation(float(np.abs(x.mean() - self.mean) / self.std), heat, bin_masses(heat))

    def batch_scores(self, fwd, model):
        return np.abs(fwd.x.flatten(1).mean(1).numpy() - self.mean) / self.std

    def to_dict(self, folder=None):
        return {"kind": self.kind, "mean": self.mean, "std": self.std}

    @classmethod
    def from_dict(cls, d, folder):
        return cls(d["mean"], d["std"])
'''


@pytest.fixture
def outside_detector(tmp_path, monkeypatch):
    """The module above, importable from a folder outside the package; imported (registered) for the test only."""
    from infer_bt.ood.detector import DETECTORS

    (tmp_path / "plugin").mkdir()
    (tmp_path / "plugin" / "brightness_detector.py").write_text(MODULE)
    monkeypatch.syspath_prepend(str(tmp_path / "plugin"))
    importlib.import_module("brightness_detector")
    yield "brightness"
    DETECTORS.pop("brightness", None)
    sys.modules.pop("brightness_detector", None)


def test_an_outside_detector_is_calibrated_listed_and_drives_a_mission(tmp_path, tiny_trained, run_cli, outside_detector):
    folder = tiny_trained.save(tmp_path / "m")
    code, out, err = run_cli("calibrate", "--model", folder, "--data", tiny_trained.calib, "--detector", "vib_kl",
                             "--chunk", "20", "--alpha", "0.4", "--debounce", "1")
    assert code == 0, err
    cal = json.loads((folder / "band.json").read_text())
    assert cal["detectors"]["brightness"]["detector"]["kind"] == "brightness"  # fitted beside the shipped ones
    assert "brightness" in out

    code, out, _ = run_cli("detectors", "--json")
    listed = json.loads(out)
    assert code == 0 and "an outside detector" in listed["brightness"]["help"]
    assert listed["brightness"]["module"] == "brightness_detector" and "proximity" in listed

    mission = tmp_path / "m.yaml"
    mission.write_text(f"""name: outside
policy: {folder}
detector: brightness
detection: {{n_consecutive: 1}}
world:
  segments:
    - {{kind: corridor, length_m: 20, turns: 0, pedestrians_per_100m: 0}}
legs:
  - {{name: a, end_m: 6, time_budget_s: 8}}
""")
    code, _, err = run_cli("validate", mission)
    assert code == 0, err
    code, _, err = run_cli("run", mission, "--json", tmp_path / "run.json", "--quiet")
    assert code == 0, err
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["detector"] == "brightness" and summary["ticks"] > 0
    assert any(s is not None for s in summary["track"]["score"])  # its scores drove the tree


def test_without_its_module_the_kind_is_unknown(tmp_path):
    from infer_bt.ood.detector import load_detector

    with pytest.raises(ValueError, match="unknown detector kind 'brightness'"):
        load_detector({"kind": "brightness", "mean": 0.5, "std": 0.1}, tmp_path)
