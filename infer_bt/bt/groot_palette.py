"""The node palette as a Groot2 ``TreeNodesModel``: the project's nodes, their parameters and ports, for authoring.

Groot2 knows BT.CPP's own standard nodes (`btcpp_nodes`, Sequence, Fallback, Inverter, …); this file adds every
other node a tree here may use, so a tree drawn in Groot2 validates and runs as it is (`infer-bt nodes --groot`).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

from .palette import PALETTE, REQUIRED, NodeType

# what Groot2 ships with: left out of the model
GROOT_BUILTINS = ("Sequence", "Fallback", "ReactiveSequence", "ReactiveFallback", "SequenceWithMemory", "Parallel",
                  "Inverter", "RetryUntilSuccessful", "Repeat", "KeepRunningUntilFailure", "ForceSuccess",
                  "ForceFailure", "Delay", "Timeout", "Sleep", "AlwaysSuccess", "AlwaysFailure")


def _category(nt: NodeType) -> str:
    if nt.kind == "composite":
        return "Control"
    if nt.kind == "decorator":
        return "Decorator"
    return "Condition" if nt.cls.__module__.endswith(".conditions") else "Action"


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def groot_palette() -> str:
    """The ``<root><TreeNodesModel>`` XML, one element per node type Groot2 does not know."""
    root = ET.Element("root", BTCPP_format="4")
    model = ET.SubElement(root, "TreeNodesModel")
    for tag, nt in PALETTE.items():
        if tag in GROOT_BUILTINS:
            continue
        el = ET.SubElement(model, _category(nt), ID=tag)
        for name, p in nt.params.items():
            attrs = {"name": name, "type": p.tunable.type.__name__ if p.tunable else _type_name(p.type)}
            if p.default is not REQUIRED and p.default is not None:
                attrs["default"] = str(p.default).lower() if isinstance(p.default, bool) else str(p.default)
            param = ET.SubElement(el, "input_port", attrs)
            param.text = (f"{p.tunable.description} ({p.tunable.range_text()}; left out: ${p.tunable.name})"
                         if p.tunable else p.type_name())
        for name, port in nt.ports.items():
            attrs = {"name": name, "type": _type_name(port.type)}
            if port.key:
                attrs["default"] = "{" + port.key.lstrip("/") + "}"
            ET.SubElement(el, f"{'input' if port.direction == 'in' else 'output'}_port", attrs).text = port.description
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"
