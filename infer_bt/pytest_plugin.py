"""pytest plugin (registered as the ``infer_bt`` entry point): the ``tree_harness`` fixture.

``tree_harness(tree, script, **kwargs)`` builds a `infer_bt.testing.TreeHarness`; see that class for the arguments.
"""

from __future__ import annotations

import pytest

from .testing import TreeHarness


@pytest.fixture
def tree_harness():
    """Factory for `TreeHarness` objects: ``h = tree_harness("infer", "ok*10, ood:R*3"); h.run(40)``."""
    return TreeHarness
