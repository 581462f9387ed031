"""The detector registry: every kind that can be calibrated and run, by name, with what it declares.

A kind is a `Detector` subclass registered with `detector.register`. The kinds in this package register when this
module imports them; another package adds its own through an ``infer_bt.detectors`` entry point (a module that
registers its kinds when imported), and a script or test simply imports its module. The shipped kinds, the
baselines, the aliases of older band.json files, the names the CLI accepts, its help and `infer-bt detectors` all
come from here.
"""

from __future__ import annotations

from importlib.metadata import entry_points

from . import authors as _authors  # noqa: F401  (registers vib_kl_authors)
from . import baselines as _baselines  # noqa: F401  (registers flow, rnd, ae, vae_r, vae_kl)
from . import posterior as _posterior  # noqa: F401  (registers vib_kl, mahalanobis)
from . import proximity as _proximity  # noqa: F401  (registers proximity; patch via ood.patch)
from .detector import DETECTORS, Detector

ENTRY_POINTS = "infer_bt.detectors"
_plugins_loaded = False


def _load_plugins() -> None:
    """Import every installed ``infer_bt.detectors`` entry point once (each registers its kinds)."""
    global _plugins_loaded
    if not _plugins_loaded:
        _plugins_loaded = True
        for ep in entry_points(group=ENTRY_POINTS):
            ep.load()


def registry() -> dict[str, type[Detector]]:
    """Every registered kind by name (aliases left out), in the order tables list them (`Detector.rank`)."""
    _load_plugins()
    kinds = {cls.kind: cls for cls in DETECTORS.values()}
    return dict(sorted(kinds.items(), key=lambda kv: kv[1].rank))


def _own(cls: type[Detector]) -> bool:
    return cls.__module__.split(".")[0] == "infer_bt"


def shipped() -> tuple[str, ...]:
    """This package's kinds fitted by `infer-bt calibrate` alone (this project's and the paper's detectors)."""
    return tuple(k for k, c in registry().items() if _own(c) and not c.trained)


def baselines() -> tuple[str, ...]:
    """This package's kinds whose nets `infer-bt train-baseline` trains first (the paper's Table I baselines)."""
    return tuple(k for k, c in registry().items() if _own(c) and c.trained)


def calibratable() -> tuple[str, ...]:
    """Every kind calibration can make a folder's default: all but those trained first."""
    return tuple(k for k, c in registry().items() if not c.trained)


def canonical(name: str) -> str:
    """A kind's name for any of its names (older band.json files call the paper's KL ``kl``)."""
    registry()
    return DETECTORS[name].kind if name in DETECTORS else name


def legacy(name: str) -> str:
    """The name band.json's ``scores``, ``bands`` and report keys have always used for a kind (its first alias)."""
    cls = registry().get(name)
    return cls.aliases[0] if cls is not None and cls.aliases else name


def help_text() -> str:
    """One line per kind: its name and what it is."""
    return "; ".join(f"{k}: {c.help}" if c.help else k for k, c in registry().items())
