"""Loading trees from YAML or BT.CPP XML into py_trees, through py_trees' own XML parser.

A YAML tree is translated into the same element tree a BT.CPP XML file parses to, then both are checked against the
palette (with the file's line numbers) and built by ``py_trees.parsers.behaviour_tree_xml.build_tree_from_xml``
with the palette as its node registry — so the two formats share one set of semantics: ports, ``{key}`` remapping,
subtrees, constructor parameters. What the loader adds before handing over:

* every error as one ``file:line: node path: message`` line (`SpecError`), never a traceback;
* ``$name`` parameters, filled from the tree's ``parameters:`` and a mission's overrides;
* unmapped ports wired to the palette's default keys (also through subtrees), so plain trees need no wiring;
* deterministic node names (py_trees would append random UUIDs), so traces and live views are stable;
* BT.CPP's ``ReactiveSequence``/``ReactiveFallback`` as memoryless py_trees composites, ``SequenceWithMemory`` as
  one with memory; its other standard nodes are in the palette (`btcpp_nodes`);
* a node parameter a tree leaves out follows the tunable it is declared with (`tree_parameters`).

YAML tree file::

    name: infer
    parameters: [t_max_tries]        # the tunables it exposes; or NAME: VALUE, the tree's own value
    root:
      Sequence:
        memory: false
        children:
          - Perceive
          - RecoveryRetry:
              num_failures: $t_max_tries   # left out, it would follow t_max_tries anyway
              child: {Backtrack: {distance_m: 1.5}}
    subtrees: {}          # optional: ID -> node, used as {SubTree: {ID: ...}}
"""

from __future__ import annotations

import difflib
import typing
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import py_trees
from py_trees.parsers import behaviour_tree_xml as btxml

from ..specfile import MAX_DEPTH, Setting, SpecError
from .palette import PALETTE, NodeType, node_registry
from .services import Services
from .tree_source import MAIN_ID, TreeSource, convert, find_tree, read_tree, scalar

SUBTREE_TAGS = ("SubTree", "SubTreePlus")
MAX_NODES = 5000  # nodes in the built tree, subtrees expanded: far above any real tree, far below a hang


# --- checking -------------------------------------------------------------------------------------------------
def _null_child() -> py_trees.behaviour.Behaviour:
    return py_trees.behaviours.Success(name="child")


class _Checker:
    def __init__(self, src: TreeSource, params: dict[str, Setting]):
        self.src = src
        self.params = params
        self.default_keys: dict[str, set[str]] = {}  # BehaviorTree ID -> default key names it uses
        self.sizes: dict[str, int] = {}  # BehaviorTree ID -> nodes, subtrees expanded
        self.size = 0  # nodes counted so far in the BehaviorTree being checked

    def fail(self, el: ET.Element, where: str, msg: str) -> typing.NoReturn:
        raise SpecError(self.src.path, self.src.lines.get(id(el)), where, msg)

    def run(self) -> None:
        done: set[str] = set()
        order = [self.src.main_id] + [i for i in self.src.bt_index if i != self.src.main_id]
        for bt_id in order:
            self.tree(bt_id, done, ())

    def tree(self, bt_id: str, done: set[str], stack: tuple, ref: ET.Element | None = None) -> set[str]:
        """Check the BehaviorTree ``bt_id``, reached through the SubTree element ``ref`` (whose line an error names:
        a YAML subtree has no line of its own)."""
        at = self.src.lines.get(id(ref if ref is not None else self.src.bt_index[bt_id]))
        if bt_id in stack:
            raise SpecError(self.src.path, at, bt_id, f"subtree cycle: {' -> '.join(stack + (bt_id,))}")
        if bt_id in done:
            return self.default_keys[bt_id]
        if len(stack) >= MAX_DEPTH:
            raise SpecError(self.src.path, at, bt_id, f"subtrees nested deeper than {MAX_DEPTH} levels")
        bt = self.src.bt_index[bt_id]
        keys: set[str] = set()
        root = list(bt)[0]
        outer, self.size = self.size, 0
        self.node(root, bt_id if bt_id != MAIN_ID else "", keys, stack + (bt_id,), done, (), 0)
        self.sizes[bt_id] = self.size
        self.size = outer
        done.add(bt_id)
        self.default_keys[bt_id] = keys
        return keys

    def count(self, el: ET.Element, where: str, n: int) -> None:
        self.size += n
        if self.size > MAX_NODES:
            self.fail(el, where, f"the tree has more than {MAX_NODES} nodes with its subtrees expanded")

    def node(self, el: ET.Element, parent: str, keys: set[str], stack: tuple, done: set[str],
             memory: tuple[str, ...], depth: int) -> None:
        tag = el.tag
        where = f"{parent}/{el.get('name', tag)}" if parent else el.get("name", tag)
        if depth >= MAX_DEPTH:
            self.fail(el, where, f"nested deeper than {MAX_DEPTH} levels")
        if tag in SUBTREE_TAGS:
            sid = el.get("ID")
            if sid not in self.src.bt_index:
                self.fail(el, where, f"SubTree ID {sid!r} is not defined (defined: {', '.join(self.src.bt_index) or 'none'})")
            if len(el):
                self.fail(el, where, "a SubTree takes no children")
            if "name" not in el.attrib:
                el.set("name", sid)
            sub_keys = self.tree(sid, done, stack, el)
            self.count(el, where, 1 + self.sizes[sid])
            for k in sub_keys:
                el.attrib.setdefault(k, "{" + k + "}")
                keys.add(k)
            if memory and self.every_tick_inside(sid):
                self.warn(el, where, f"subtree {sid} holds a node that must run every tick", memory[-1])
            return
        self.count(el, where, 1)
        nt = PALETTE.get(tag)
        if nt is None:
            close = difflib.get_close_matches(tag, list(PALETTE) + list(SUBTREE_TAGS), 1)
            self.fail(el, where, f"unknown node type {tag!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                      + "; `infer-bt nodes` lists the palette")
        n = len(el)
        if nt.kind == "leaf" and n:
            self.fail(el, where, f"{tag} is a leaf and takes no children")
        if nt.kind == "decorator" and n != 1:
            self.fail(el, where, f"{tag} is a decorator and takes exactly one child (a `child:`), found {n}")
        if nt.kind == "composite" and n == 0:
            self.fail(el, where, f"{tag} is a composite and needs at least one child")
        values = self.attributes(el, nt, where, keys)
        if getattr(nt.cls, "EVERY_TICK", False) and memory:
            self.warn(el, where, f"{tag} must run every tick", memory[-1])
        if tag in ("ReactiveSequence", "ReactiveFallback"):
            el.tag = "Sequence" if tag == "ReactiveSequence" else "Selector"
            el.set("memory", "false")
        elif tag == "SequenceWithMemory":
            el.tag = "Sequence"
            el.set("memory", "true")
            memory = memory + (f"{where} ({tag})",)
        elif "memory" in nt.params and values.get("memory", nt.params["memory"].default) is True:
            memory = memory + (f"{where} ({tag} with memory)",)
        names: dict[str, int] = {}
        for child in el:
            base = child.get("name") or (child.get("ID") if child.tag in SUBTREE_TAGS else None) or child.tag
            names[base] = names.get(base, 0) + 1
            if "name" not in child.attrib:
                child.set("name", base if names[base] == 1 else f"{base}_{names[base]}")
            elif names[base] > 1:
                self.fail(child, where, f"two children are named {base!r}")
            self.node(child, where, keys, stack, done, memory, depth + 1)
        if "name" not in el.attrib:
            el.set("name", tag)

    def every_tick_inside(self, bt_id: str, seen: set[str] | None = None) -> bool:
        seen = set() if seen is None else seen
        seen.add(bt_id)
        for e in self.src.bt_index[bt_id].iter():
            if e.tag in SUBTREE_TAGS and e.get("ID") in self.src.bt_index and e.get("ID") not in seen:
                if self.every_tick_inside(str(e.get("ID")), seen):
                    return True
            elif e.tag in PALETTE and getattr(PALETTE[e.tag].cls, "EVERY_TICK", False):
                return True
        return False

    def warn(self, el: ET.Element, where: str, what: str, under: str) -> None:
        line = self.src.lines.get(id(el))
        self.src.warnings.append(
            f"{self.src.path}:{line}: {where}: warning: {what}, but it sits under {under}, which resumes its running "
            "child and skips the nodes before it, so this runs once and then no more; use ReactiveSequence / "
            "ReactiveFallback (in YAML: memory: false) above it")

    def value(self, el: ET.Element, where: str, k: str, v: str, tp: Any, what: str,
              sources: dict[str, Setting] | None = None) -> Any:
        """Convert one attribute; a ``$name`` value's error names where the parameter was set."""
        setting = None
        if v.startswith("$"):
            pname = v[1:]
            setting = self.params.get(pname)
            if setting is None:
                self.fail(el, f"{where}.{k}", f"unknown tree parameter ${pname} (parameters: {', '.join(self.params) or 'none'})")
            if sources is not None:
                sources[k] = setting
            v = scalar(setting.value)
            el.set(k, v)
        if tp is None:
            return v
        try:
            return convert(v, tp)
        except ValueError as e:
            if setting is not None:
                raise setting.error(f"{v!r}: {e} (for {where}.{k})") from None
            self.fail(el, f"{where}.{k}", f"{what}{v!r}: {e}")

    def attributes(self, el: ET.Element, nt: NodeType, where: str, keys: set[str]) -> dict[str, Any]:
        values: dict[str, Any] = {}
        sources: dict[str, Setting] = {}
        for k, p in nt.params.items():  # left out, a tunable's parameter follows the tree's value of it, else its default
            if k not in el.attrib and p.tunable is not None:
                if p.tunable.name in self.params:
                    el.set(k, "$" + p.tunable.name)
                elif p.default is not None:
                    el.set(k, scalar(p.default))
        for k, v in list(el.attrib.items()):
            if k == "name":
                continue
            if k in nt.ports:
                if v.startswith("$"):
                    v = self.value(el, where, k, v, None, "")
                try:
                    key = btxml.is_key(v)
                except ValueError as e:
                    self.fail(el, f"{where}.{k}", str(e))
                if not key:
                    self.value(el, where, k, v, nt.ports[k].type, "constant for this port: ")
                continue
            if k not in nt.params:
                known = [*nt.params, *nt.ports]
                close = difflib.get_close_matches(k, known, 1)
                self.fail(el, f"{where}.{k}", f"{nt.tag} has no parameter {k!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                          + f"; it takes: {', '.join(known) or 'nothing'}")
            values[k] = self.value(el, where, k, v, nt.params[k].type, "", sources)
        for k, p in nt.params.items():
            if p.required and k not in el.attrib:
                self.fail(el, f"{where}.{k}", f"required parameter of {nt.tag} is missing")
        for k, port in nt.ports.items():
            if k not in el.attrib and port.key:
                name = port.key.lstrip("/")
                el.set(k, "{" + name + "}")
                keys.add(name)
        self.construct(el, nt, where, values, sources)
        return values

    def construct(self, el: ET.Element, nt: NodeType, where: str, values: dict[str, Any],
                  sources: dict[str, Setting]) -> None:
        """Build the node alone with these values, so a constraint between parameters fails here, with the line: a
        mission's, when one of the values came from the mission, else the node's."""
        if not nt.project and nt.kind != "decorator":
            return  # py_trees' composites: the parser turns their string parameters into objects
        kwargs: dict[str, Any] = dict(values)
        if nt.project:
            kwargs["services"] = None
        if nt.kind == "decorator":
            kwargs["child"] = _null_child()
        try:
            nt.cls(name="check", **kwargs)
        except (ValueError, TypeError) as e:
            given = [s for s in sources.values() if s.source not in ("tree", "default")]  # a mission's
            if given:
                raise given[0].error(f"{where} cannot use this value: {e}") from None
            self.fail(el, where, f"{nt.tag}: {e}")


def effective_parameters(src: TreeSource, overrides: dict[str, Any] | None = None) -> dict[str, Setting]:
    """The tree's parameters with a mission's overrides (`Setting` values, or plain values from Python callers such
    as the test harness); an override of a parameter the tree does not declare is bad input at its own line."""
    out = dict(src.parameters)
    for k, s in (overrides or {}).items():
        if not isinstance(s, Setting):
            s = Setting(s, "params", None, str(k), "caller")
        if k not in src.parameters:
            raise s.error(f"tree {src.name or src.path.stem!r} ({src.path}) has no parameter {k!r} "
                          f"(it declares: {', '.join(src.parameters) or 'none'})")
        out[k] = s
    return out


def check_tree(src: TreeSource, overrides: dict[str, Any] | None = None) -> TreeSource:
    """Validate against the palette and prepare for building (in place); raises `SpecError`. Warnings (a per-tick
    node under a composite with memory) go to ``src.warnings``."""
    src.effective = effective_parameters(src, overrides)
    src.warnings = []
    _Checker(src, src.effective).run()
    return src


# --- building -------------------------------------------------------------------------------------------------
def build_tree(src: TreeSource, services: Services) -> py_trees.behaviour.Behaviour:
    """Build a checked tree with py_trees' XML parser; the palette (with ``services``) is its registry."""
    registry = node_registry(services)
    bt = src.bt_index[src.main_id]
    try:
        table = btxml.build_subtree_remapping(bt, src.bt_index, {}, "/")
        return btxml.build_tree_from_xml(bt, remapping_table=table, node_registry=registry, bt_index=src.bt_index,
                                         subtree_namespace="/", parent_names_str="")
    except (btxml.XMLParserError, ValueError, TypeError, KeyError) as e:
        cause = e.__cause__ or e
        root = list(bt)[0]  # the checks before building name the line of each node; this is the tree's own
        raise SpecError(src.path, src.lines.get(id(root)), root.get("name", root.tag), f"cannot build the tree: {cause}") from None


def load_tree(name_or_path: str | Path, services: Services, overrides: dict[str, Any] | None = None,
              clear_blackboard: bool = True) -> tuple[py_trees.behaviour.Behaviour, TreeSource]:
    """Find, read, check and build a tree. The py_trees blackboard is process-global: by default it is cleared first,
    so keys from a previous tree in the same process cannot leak into this one."""
    src = check_tree(read_tree(find_tree(name_or_path)), overrides)
    if clear_blackboard:
        py_trees.blackboard.Blackboard.clear()
    return build_tree(src, services), src


def to_xml(src: TreeSource) -> str:
    """A checked tree as BT.CPP XML (for Groot2): the main tree and its subtrees, ports wired explicitly."""
    root = ET.Element("root", BTCPP_format="4", main_tree_to_execute=src.main_id if src.main_id != MAIN_ID else (src.name or "main"))
    for bt_id, bt in src.bt_index.items():
        el = ET.fromstring(ET.tostring(bt))
        if bt_id == MAIN_ID:
            el.set("ID", src.name or "main")
        root.append(el)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"
