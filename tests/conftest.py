import numpy as np
import pytest

from infer_bt.sim.spec import SegmentSpec, WorldSpec


def world_spec(kind: str = "corridor", length: float = 30.0, peds: float = 0.0, clutter: float = 2.0, style: str = "campus") -> WorldSpec:
    return WorldSpec(style=style, segments=[SegmentSpec(kind=kind, length_m=length, pedestrians_per_100m=peds, clutter_per_10m=clutter)])


@pytest.fixture
def rng():
    return np.random.default_rng(0)
