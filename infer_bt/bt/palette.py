"""The node palette: every node type a tree file may use, with its parameters, ports and statuses.

The palette is the single source for the YAML loader, the XML loader (as the py_trees parser's node registry) and
the documentation (`infer-bt nodes`, ``docs/nodes.md``). Built-in py_trees composites and decorators are listed with
the parameters their constructors take; the project's behaviours add typed blackboard ports.
"""

from __future__ import annotations

import inspect
import types
import typing
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal

import py_trees

from ..tree_parameters import TreeParameter, declaration
from .authors_recovery import AuthorsRecovery
from .base import port_keys
from .btcpp_nodes import BTCPP_NODES
from .composites import RandomChoice, RecoveryRetry
from .conditions import (
    AttemptsBelow,
    BinOOD,
    FrozenView,
    GoalUnreachable,
    HeatmapLeans,
    InDistribution,
    LegReached,
    PathClear,
    RouteTurns,
    SuddenOnset,
    TriedHere,
)
from .navigation import FollowPolicy, ResumeNavigation
from .perceive import Perceive
from .recovery_actions import Backtrack, Creep, GetHelp, Recheck, RotateLeft, RotateRight, Wait
from .services import Services

PROJECT_NODES: tuple[type, ...] = (
    Perceive, InDistribution, FollowPolicy, LegReached, BinOOD, SuddenOnset, HeatmapLeans, FrozenView, AttemptsBelow,
    TriedHere, PathClear, RouteTurns, GoalUnreachable,
    RotateLeft, RotateRight, Backtrack, Creep, Wait, Recheck, ResumeNavigation, GetHelp, RecoveryRetry, RandomChoice,
    AuthorsRecovery,
)
# py_trees decorators that make sense in a simulated-time executive (its Timeout and OneShot read wall-clock or enums;
# its Repeat is replaced by BT.CPP's, `btcpp_nodes.Repeat`, which takes py_trees' num_success too).
BUILTIN_DECORATORS = ("Inverter", "Retry", "SuccessIsFailure", "FailureIsSuccess", "FailureIsRunning",
                      "RunningIsFailure", "RunningIsSuccess", "SuccessIsRunning", "PassThrough")
REQUIRED = object()
BTCPP_CONTROLS = ("Fallback", "ReactiveSequence", "ReactiveFallback", "SequenceWithMemory")
_SKIP = {"self", "name", "child", "children", "services", "behaviour_class_name", "kwargs", "args"}


@dataclass(frozen=True)
class Param:
    """One constructor parameter of a node type.

    Attributes:
        type: its checked type (`tree_parameters.tuned` for one fed by a tunable).
        default: what it takes when a tree leaves it out (REQUIRED: it must be given).
        tunable: the tunable it is fed by (None: a plain parameter). Left out of a tree, it takes the tree's value of
            that tunable when the tree exposes it, else its constructor's "off" default, else the declared default.
    """

    type: Any
    default: Any = REQUIRED
    tunable: TreeParameter | None = None

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    def type_name(self) -> str:
        tp = self.type
        if self.tunable is not None:
            return f"{self.tunable.type.__name__} ({self.tunable.range_text()}; `${self.tunable.name}`)"
        if typing.get_origin(tp) is typing.Annotated:
            base, *meta = typing.get_args(tp)
            bounds = [f"{op} {getattr(m, attr)}" for m in meta for attr, op in
                      (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
                      for m in getattr(m, "metadata", [m]) if getattr(m, attr, None) is not None]
            return f"{base.__name__} ({', '.join(bounds)})" if bounds else base.__name__
        if typing.get_origin(tp) is Literal:
            return " | ".join(repr(a) for a in typing.get_args(tp))
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            return " | ".join(Param(a).type_name() for a in typing.get_args(tp))
        return getattr(tp, "__name__", str(tp))


@dataclass(frozen=True)
class Port:
    direction: str  # "in" | "out"
    type: Any
    key: str | None
    description: str
    default: Any = None


@dataclass(frozen=True)
class NodeType:
    tag: str
    kind: str  # "leaf" | "decorator" | "composite"
    cls: type
    doc: str
    statuses: str
    params: dict[str, Param] = field(default_factory=dict)
    ports: dict[str, Port] = field(default_factory=dict)

    @property
    def project(self) -> bool:
        """A node built with the run's services (this project's behaviours and BT.CPP's standard nodes)."""
        return self.cls in PROJECT_NODES or self.cls in BTCPP_NODES

    @property
    def btcpp(self) -> bool:
        return self.cls in BTCPP_NODES or self.tag in BTCPP_CONTROLS


def _plain(tp: Any) -> Any:
    """``Annotated[float, Field(...)]`` as ``float`` (also inside ``X | None``)."""
    if typing.get_origin(tp) is typing.Annotated:
        return typing.get_args(tp)[0]
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = tuple(_plain(a) for a in typing.get_args(tp))
        return typing.Union[args] if args else tp
    return tp


def _tuned_part(tp: Any) -> Any:
    """``tuned(x) | None`` as ``tuned(x)``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return next((a for a in typing.get_args(tp) if declaration(a) is not None), tp)
    return tp


def _params(cls: Any) -> dict[str, Param]:
    """A class's constructor parameters with their checked types (``bt/params.py``). py_trees' XML parser converts
    attribute strings by the constructor's signature and does not read ``Annotated``, so the class is given a
    signature with the plain types; the loader checks the ranges before building."""
    hints = typing.get_type_hints(cls.__init__, include_extras=True)
    out = {}
    sig = inspect.signature(cls.__init__)
    for p in sig.parameters.values():
        if p.name in _SKIP or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
            continue
        tp = hints.get(p.name, str)
        tunable = declaration(_tuned_part(tp))
        if tunable is not None and typing.get_args(_tuned_part(tp))[0] is not tunable.type:
            raise TypeError(f"{cls.__name__}.{p.name}: annotated as {_tuned_part(tp)}, but {tunable.name} is declared "
                            f"a {tunable.type.__name__}")
        default = p.default if p.default is not p.empty else tunable.default if tunable is not None else REQUIRED
        out[p.name] = Param(tp, default, tunable)
    if cls in PROJECT_NODES or cls in BTCPP_NODES:
        plain = [q.replace(annotation=_plain(hints[q.name])) if q.name in hints else q for q in sig.parameters.values()]
        cls.__init__.__signature__ = sig.replace(parameters=plain)
    return out


def _ports(cls: Any) -> dict[str, Port]:
    keys = port_keys(cls)
    out = {}
    for direction, ports in (("in", cls.INPUT_PORTS), ("out", cls.OUTPUT_PORTS)):
        for name, info in ports.items():
            out[name] = Port(direction, info.data_type, keys.get(name), info.description, info.default_value)
    return out


def _doc(cls: type) -> str:
    return inspect.cleandoc(cls.__doc__ or "").split("\n\n")[0].replace("\n", " ")


def _build() -> dict[str, NodeType]:
    nodes: dict[str, NodeType] = {}
    memory = {"memory": Param(bool, True)}
    nodes["Sequence"] = NodeType("Sequence", "composite", py_trees.composites.Sequence,
                                 "Tick children in order until one fails or runs. memory: resume from the running child "
                                 "(true) or restart from the first each tick (false).",
                                 "FAILURE/RUNNING as its first child that is not SUCCESS; SUCCESS if all succeed", memory)
    nodes["Selector"] = NodeType("Selector", "composite", py_trees.composites.Selector,
                                 "Tick children in priority order until one succeeds or runs (a fallback). With memory "
                                 "false a higher-priority child that succeeds or runs pre-empts a running lower one.",
                                 "SUCCESS/RUNNING as its first child that is not FAILURE; FAILURE if all fail", memory)
    nodes["Fallback"] = NodeType("Fallback", "composite", py_trees.composites.Selector, "BT.CPP name of Selector.",
                                 nodes["Selector"].statuses, memory)
    nodes["ReactiveSequence"] = NodeType("ReactiveSequence", "composite", py_trees.composites.Sequence,
                                         "BT.CPP name of a Sequence with memory false.", nodes["Sequence"].statuses)
    nodes["ReactiveFallback"] = NodeType("ReactiveFallback", "composite", py_trees.composites.Selector,
                                         "BT.CPP name of a Selector with memory false.", nodes["Selector"].statuses)
    nodes["SequenceWithMemory"] = NodeType("SequenceWithMemory", "composite", py_trees.composites.Sequence,
                                           "BT.CPP name of a Sequence with memory true.", nodes["Sequence"].statuses)
    nodes["Parallel"] = NodeType("Parallel", "composite", py_trees.composites.Parallel,
                                 "Tick all children every tick.", "per policy: success_on_all or success_on_one",
                                 {"policy": Param(Literal["success_on_all", "success_on_one"], "success_on_one")})
    for tag in BUILTIN_DECORATORS:
        cls = getattr(py_trees.decorators, tag)
        nodes[tag] = NodeType(tag, "decorator", cls, _doc(cls), "see py_trees.decorators." + tag, _params(cls))
    for cls in (*PROJECT_NODES, *BTCPP_NODES):
        kind = "decorator" if issubclass(cls, py_trees.decorators.Decorator) else \
            "composite" if issubclass(cls, py_trees.composites.Composite) else "leaf"
        nodes[cls.__name__] = NodeType(cls.__name__, kind, cls, _doc(cls), getattr(cls, "STATUSES", ""), _params(cls), _ports(cls))
    return nodes


PALETTE: dict[str, NodeType] = _build()


def node_registry(services: Services) -> dict[str, Any]:
    """The py_trees XML parser's registry: project nodes with the run's services injected."""
    return {tag: partial(nt.cls, services=services) for tag, nt in PALETTE.items() if nt.project}


def palette_markdown() -> str:
    """The palette as a Markdown reference (``docs/nodes.md``)."""
    lines = ["# Node palette", "",
             "Every node type a tree file (`trees/*.yaml` or BT.CPP XML) may use. Generated by `infer-bt nodes "
             "--markdown`; do not edit by hand.", "",
             "Ports are py_trees 2.6 typed ports. A port a tree leaves unmapped is wired to its default key; map it "
             "explicitly (`port: \"{other_key}\"`) to wire it elsewhere. Parameters may be given literally or as "
             "`$name`, a tree parameter a mission can override. A parameter shown with `$name` is fed by that "
             "tunable (`infer_bt/tree_parameters.py`, its one declaration): left out of a tree, it takes the tree's "
             "value of it when the tree exposes it (`parameters:`; an XML tree exposes every tunable), else the "
             "default shown.", ""]
    for group, members in (("Project behaviours", [n for n in PALETTE.values() if n.project and not n.btcpp]),
                           ("BehaviorTree.CPP standard nodes", [n for n in PALETTE.values() if n.btcpp]),
                           ("py_trees composites and decorators",
                            [n for n in PALETTE.values() if not n.project and not n.btcpp])):
        lines += [f"## {group}", ""]
        for n in members:
            lines += [f"### `{n.tag}` ({n.kind})", "", n.doc, ""]
            if n.params:
                lines += ["| parameter | type | default |", "|---|---|---|"]
                lines += [f"| `{k}` | {p.type_name().replace('|', chr(92) + '|')} | "  # a pipe inside a cell: escaped
                          f"{'required' if p.required else f'`{p.default!r}`'} |" for k, p in n.params.items()]
                lines.append("")
            if n.ports:
                lines += ["| port | direction | type | default key | description |", "|---|---|---|---|---|"]
                lines += [f"| `{k}` | {p.direction} | {getattr(p.type, '__name__', p.type)} | `{p.key}` | {p.description} |"
                          for k, p in n.ports.items()]
                lines.append("")
            if n.statuses:
                lines += [f"Statuses: {n.statuses}.", ""]
    return "\n".join(lines).rstrip() + "\n"
