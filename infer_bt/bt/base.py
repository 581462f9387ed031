"""`ServiceBehaviour`: a py_trees behaviour with typed ports and the run's `Services`.

Ports are py_trees 2.6 ports (`py_trees.ports`), so the BT.CPP XML parser and this project's YAML loader wire them
the same way. Each project behaviour also names a default blackboard key per port (`DEFAULT_KEYS`): the loader wires
every port a tree file leaves unmapped to that key, so ordinary trees need no wiring at all, while a tree that wants
two perceptions (say) remaps them explicitly, as in BT.CPP (``perception="{left_perception}"``).
"""


from typing import Any, ClassVar

import py_trees
from py_trees.ports import BehaviourWithPorts, PortsMixin

from .services import Services


class ServiceBehaviour(BehaviourWithPorts):
    """Base of the project's leaves. Subclasses declare INPUT_PORTS, OUTPUT_PORTS, DEFAULT_KEYS and STATUSES."""

    DEFAULT_KEYS: ClassVar[dict[str, str]] = {}
    STATUSES: ClassVar[str] = ""

    def __init__(self, name: str, services: Services, **kwargs: Any):
        super().__init__(name=name, **kwargs)
        self.services = services

    @property
    def robot(self):
        return self.services.robot

    def read(self, port: str, default: Any = None) -> Any:
        """An input port's value, or ``default`` when nothing was written yet."""
        try:
            return self.get_input(port)
        except py_trees.ports.NoDataAvailable:
            return default

    def last(self, port: str, default: Any = None) -> Any:
        """An output port's current value (what this or another writer last put there)."""
        try:
            return self.get_last_output(port)
        except py_trees.ports.NoDataAvailable:
            return default


def port_keys(cls: type[PortsMixin]) -> dict[str, str]:
    """Default blackboard key of each port of a palette class ({} for py_trees built-ins)."""
    return dict(getattr(cls, "DEFAULT_KEYS", {}))
