"""The detectors that ship, by name, and how a model folder's band.json names its calibrated ones.

band.json keeps the entries it always had for the folder's default detector (``score``, ``band``, ``bins``,
``onset``) and adds ``detector`` (that detector's name) and ``detectors``: one complete entry per other detector
calibrated with the same model (``{"detector": …, "band": …, "bins": …, "onset": …, "smoother": …}``), which is what
``--detector NAME`` loads. Folders written before ``detectors`` existed load their default detector as before.
"""

from __future__ import annotations

from . import baselines as _baselines  # noqa: F401  (registers flow, rnd, ae, vae_r, vae_kl)
from . import posterior as _posterior  # noqa: F401  (registers vib_kl, mahalanobis)
from . import proximity as _proximity  # noqa: F401  (registers proximity; patch via ood.patch)
from .model_folder import (  # noqa: F401
    BASELINES,
    SHIPPED,
    calibrated_names,
    canonical_name,
    default_name,
    detector_entry,
    legacy_name,
)
