"""`BlackboardSpace`: a private py_trees blackboard, so that several trees can live in one process.

py_trees keeps one blackboard per process: its storage, key metadata, clients and activity stream are class
attributes of `py_trees.blackboard.Blackboard`, read by every client at every access. A space holds a set of its own
and installs it for the length of a ``with`` block; what the block changed stays in the space, and the blackboard
that was there before is put back. A lockstep driver (`mission.lockstep`) builds and ticks each tree inside its own
space, one at a time, so their keys (``/perception``, ``/goal`` ...) never meet.
"""

from __future__ import annotations

from typing import Any

from py_trees.blackboard import Blackboard


class BlackboardSpace:
    """One tree's blackboard, installed in py_trees for the length of a ``with`` block (not re-entrant)."""

    def __init__(self) -> None:
        self.storage: dict = {}
        self.metadata: dict = {}
        self.clients: dict = {}
        self.activity_stream: Any = None
        self._saved: tuple | None = None

    def __enter__(self) -> "BlackboardSpace":
        if self._saved is not None:
            raise RuntimeError("this blackboard space is installed already")
        self._saved = (Blackboard.storage, Blackboard.metadata, Blackboard.clients, Blackboard.activity_stream)
        Blackboard.storage, Blackboard.metadata, Blackboard.clients = self.storage, self.metadata, self.clients
        Blackboard.activity_stream = self.activity_stream
        return self

    def __exit__(self, *exc) -> None:
        # py_trees clears these dicts in place, but replaces the activity stream: keep whatever is installed now
        self.storage, self.metadata, self.clients = Blackboard.storage, Blackboard.metadata, Blackboard.clients
        self.activity_stream = Blackboard.activity_stream
        assert self._saved is not None
        Blackboard.storage, Blackboard.metadata, Blackboard.clients, Blackboard.activity_stream = self._saved
        self._saved = None
