"""Loading trees from YAML or BT.CPP XML into py_trees, through py_trees' own XML parser.

A YAML tree is translated into the same element tree a BT.CPP XML file parses to, then both are checked against the
palette (with the file's line numbers) and built by ``py_trees.parsers.behaviour_tree_xml.build_tree_from_xml``
with the palette as its node registry — so the two formats share one set of semantics: ports, ``{key}`` remapping,
subtrees, constructor parameters. What the loader adds before handing over:

* every error as one ``file:line: node path: message`` line (`SpecError`), never a traceback;
* ``$name`` parameters, filled from the tree's ``parameters:`` and a mission's overrides;
* unmapped ports wired to the palette's default keys (also through subtrees), so plain trees need no wiring;
* deterministic node names (py_trees would append random UUIDs), so traces and live views are stable;
* BT.CPP's ``ReactiveSequence``/``ReactiveFallback`` as memoryless py_trees composites.

YAML tree file::

    name: infer
    parameters: {t_max_tries: 3}
    root:
      Sequence:
        memory: false
        children:
          - Perceive
          - RecoveryRetry:
              num_failures: $t_max_tries
              child: {Backtrack: {distance_m: 1.5}}
    subtrees: {}          # optional: ID -> node, used as {SubTree: {ID: ...}}
"""

from __future__ import annotations

import difflib
import typing
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal
from xml.parsers import expat

import py_trees
from py_trees.parsers import behaviour_tree_xml as btxml

from ..specfile import SpecError, read_yaml
from .palette import PALETTE, NodeType, node_registry
from .services import Services

SUBTREE_TAGS = ("SubTree", "SubTreePlus")
TREE_KEYS = ("name", "description", "parameters", "root", "subtrees")
TREES_DIR = Path(__file__).resolve().parents[2] / "trees"


@dataclass
class TreeSource:
    """A parsed, not yet validated tree file: BehaviorTree elements plus where each element came from."""

    path: Path
    main_id: str
    bt_index: dict[str, ET.Element]
    lines: dict[int, int] = field(default_factory=dict)  # id(element) -> line
    parameters: dict[str, Any] = field(default_factory=dict)
    name: str = ""
    description: str = ""


def find_tree(name_or_path: str | Path) -> Path:
    """A tree file: a path, or a name looked up as ``trees/NAME.yaml`` / ``.xml`` (here, then in the project)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml", ".xml"):
        return p
    for folder in (Path("trees"), TREES_DIR):
        for ext in (".yaml", ".yml", ".xml"):
            if (folder / f"{p}{ext}").is_file():
                return folder / f"{p}{ext}"
    known = sorted({f.stem for d in (Path("trees"), TREES_DIR) if d.is_dir() for f in d.iterdir()
                    if f.suffix in (".yaml", ".yml", ".xml")})
    raise SpecError(p, None, None, f"no tree named {str(p)!r} (known: {', '.join(known) or 'none'})")


# --- reading --------------------------------------------------------------------------------------------------
def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def _yaml_node(src: TreeSource, data: Any, path: tuple, lines: dict, where: str) -> ET.Element:
    line = lines.get(path)
    if isinstance(data, str):
        tag, body = data, {}
    elif isinstance(data, dict) and len(data) == 1:
        tag, body = next(iter(data.items()))
        body = {} if body is None else body
        path = path + (tag,)
    else:
        raise SpecError(src.path, line, where, "a node is a node type, or a mapping with exactly one key: its type")
    if not isinstance(body, dict):
        raise SpecError(src.path, lines.get(path, line), where, f"the body of {tag} must be a mapping of parameters")
    el = ET.Element(str(tag))
    src.lines[id(el)] = lines.get(path, line) or 0
    kids: list = []
    for k, v in body.items():
        if k == "children":
            if not isinstance(v, list):
                raise SpecError(src.path, lines.get(path + (k,)), where, "children must be a list of nodes")
            kids += [(v[i], path + (k, i)) for i in range(len(v))]
        elif k == "child":
            kids.append((v, path + (k,)))
        elif isinstance(v, (dict, list)):
            raise SpecError(src.path, lines.get(path + (k,)), f"{where}/{tag}", f"{k}: must be a single value")
        else:
            el.set(str(k), _scalar(v))
    for v, p in kids:
        el.append(_yaml_node(src, v, p, lines, f"{where}/{el.get('name', tag)}"))
    return el


def read_yaml_tree(path: Path) -> TreeSource:
    data, lines = read_yaml(path)
    if not isinstance(data, dict):
        raise SpecError(path, 1, None, "a tree file must be a mapping with a root node")
    for k in data:
        if k not in TREE_KEYS:
            raise SpecError(path, lines.get((k,)), str(k), f"unknown field (fields: {', '.join(TREE_KEYS)})")
    if "root" not in data:
        raise SpecError(path, 1, "root", "required field is missing")
    params = data.get("parameters") or {}
    if not isinstance(params, dict) or any(isinstance(v, (dict, list)) for v in params.values()):
        raise SpecError(path, lines.get(("parameters",)), "parameters", "must map names to single values")
    src = TreeSource(path, "__main__", {}, parameters=dict(params), name=str(data.get("name", path.stem)),
                     description=str(data.get("description", "")))
    subtrees = data.get("subtrees") or {}
    if not isinstance(subtrees, dict):
        raise SpecError(path, lines.get(("subtrees",)), "subtrees", "must map subtree IDs to nodes")
    for bt_id, node, key in [("__main__", data["root"], ("root",))] + [(str(k), v, ("subtrees", k)) for k, v in subtrees.items()]:
        bt = ET.Element("BehaviorTree", ID=bt_id)
        bt.append(_yaml_node(src, node, key, lines, bt_id if bt_id != "__main__" else "root"))
        src.bt_index[bt_id] = bt
    return src


def read_xml_tree(path: Path) -> TreeSource:
    """Parse BT.CPP XML keeping each element's line (ElementTree drops them)."""
    try:
        text = path.read_bytes()
    except OSError as e:
        raise SpecError(path, None, None, f"cannot read: {e.strerror or e}") from None
    lines: dict[int, int] = {}
    stack: list[ET.Element] = []
    top: list[ET.Element] = []
    parser = expat.ParserCreate()

    def start(tag: str, attrs: dict) -> None:
        el = ET.Element(tag, attrs)
        lines[id(el)] = parser.CurrentLineNumber
        (stack[-1].append(el) if stack else top.append(el))
        stack.append(el)

    parser.StartElementHandler = start
    parser.EndElementHandler = lambda tag: stack.pop()
    try:
        parser.Parse(text, True)
    except expat.ExpatError as e:
        raise SpecError(path, e.lineno, None, f"XML syntax: {expat.ErrorString(e.code)}") from None
    root = top[0]
    bts = [el for el in root if el.tag == "BehaviorTree"] if root.tag != "BehaviorTree" else [root]
    if not bts:
        raise SpecError(path, lines[id(root)], None, "no <BehaviorTree> element")
    for bt in bts:
        if "ID" not in bt.attrib:
            raise SpecError(path, lines[id(bt)], "BehaviorTree", "ID attribute is missing")
        kids = list(bt)
        if len(kids) != 1:
            raise SpecError(path, lines[id(bt)], bt.get("ID"), f"a BehaviorTree has exactly one root node, found {len(kids)}")
    index = {bt.get("ID"): bt for bt in bts}
    main = root.get("main_tree_to_execute") or bts[0].get("ID")
    if main not in index:
        raise SpecError(path, lines[id(root)], "main_tree_to_execute", f"no BehaviorTree with ID {main!r}")
    return TreeSource(path, main, index, lines, name=path.stem)


def read_tree(path: str | Path) -> TreeSource:
    path = Path(path)
    return read_xml_tree(path) if path.suffix == ".xml" else read_yaml_tree(path)


# --- checking -------------------------------------------------------------------------------------------------
def _convert(value: str, tp: Any) -> Any:
    """A string parameter as ``tp``; ValueError when it is not one."""
    if typing.get_origin(tp) is Literal:
        if value not in typing.get_args(tp):
            raise ValueError(f"expected one of {', '.join(map(str, typing.get_args(tp)))}")
        return value
    if tp is bool:
        if value.lower() not in ("true", "false"):
            raise ValueError("expected true or false")
        return value.lower() == "true"
    if tp is int:
        try:
            return int(value)
        except ValueError:
            raise ValueError("expected an integer") from None
    if tp is float:
        try:
            return float(value)
        except ValueError:
            raise ValueError("expected a number") from None
    return value


class _Checker:
    def __init__(self, src: TreeSource, overrides: dict[str, Any]):
        self.src = src
        self.params = {**src.parameters, **overrides}
        self.default_keys: dict[str, set[str]] = {}  # BehaviorTree ID -> default key names it uses

    def fail(self, el: ET.Element, where: str, msg: str) -> typing.NoReturn:
        raise SpecError(self.src.path, self.src.lines.get(id(el)), where, msg)

    def run(self) -> None:
        for k in self.params:
            if not isinstance(k, str) or not k.isidentifier():
                raise SpecError(self.src.path, None, "parameters", f"{k!r} is not a valid parameter name")
        done: set[str] = set()
        order = [self.src.main_id] + [i for i in self.src.bt_index if i != self.src.main_id]
        for bt_id in order:
            self.tree(bt_id, done, ())

    def tree(self, bt_id: str, done: set[str], stack: tuple) -> set[str]:
        if bt_id in stack:
            raise SpecError(self.src.path, self.src.lines.get(id(self.src.bt_index[bt_id])), bt_id,
                            f"subtree cycle: {' -> '.join(stack + (bt_id,))}")
        if bt_id in done:
            return self.default_keys[bt_id]
        bt = self.src.bt_index[bt_id]
        keys: set[str] = set()
        root = list(bt)[0]
        self.node(root, bt_id if bt_id != "__main__" else "", keys, stack + (bt_id,), done)
        done.add(bt_id)
        self.default_keys[bt_id] = keys
        return keys

    def node(self, el: ET.Element, parent: str, keys: set[str], stack: tuple, done: set[str]) -> None:
        tag = el.tag
        where = f"{parent}/{el.get('name', tag)}" if parent else el.get("name", tag)
        if tag in SUBTREE_TAGS:
            sid = el.get("ID")
            if sid not in self.src.bt_index:
                self.fail(el, where, f"SubTree ID {sid!r} is not defined (defined: {', '.join(self.src.bt_index) or 'none'})")
            if len(el):
                self.fail(el, where, "a SubTree takes no children")
            if "name" not in el.attrib:
                el.set("name", sid)
            for k in self.tree(sid, done, stack):
                el.attrib.setdefault(k, "{" + k + "}")
                keys.add(k)
            return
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
        self.attributes(el, nt, where, keys)
        if tag in ("ReactiveSequence", "ReactiveFallback"):
            el.tag = "Sequence" if tag == "ReactiveSequence" else "Selector"
            el.set("memory", "false")
        names: dict[str, int] = {}
        for child in el:
            base = child.get("name") or (child.get("ID") if child.tag in SUBTREE_TAGS else None) or child.tag
            names[base] = names.get(base, 0) + 1
            if "name" not in child.attrib:
                child.set("name", base if names[base] == 1 else f"{base}_{names[base]}")
            elif names[base] > 1:
                self.fail(child, where, f"two children are named {base!r}")
            self.node(child, where, keys, stack, done)
        if "name" not in el.attrib:
            el.set("name", tag)

    def attributes(self, el: ET.Element, nt: NodeType, where: str, keys: set[str]) -> None:
        for k, v in list(el.attrib.items()):
            if k == "name":
                continue
            if v.startswith("$"):
                pname = v[1:]
                if pname not in self.params:
                    self.fail(el, f"{where}.{k}", f"unknown tree parameter ${pname} (parameters: {', '.join(self.params) or 'none'})")
                v = _scalar(self.params[pname])
                el.set(k, v)
            if k in nt.ports:
                try:
                    key = btxml.is_key(v)
                except ValueError as e:
                    self.fail(el, f"{where}.{k}", str(e))
                if not key:
                    try:
                        _convert(v, nt.ports[k].type)
                    except ValueError as e:
                        self.fail(el, f"{where}.{k}", f"constant {v!r} for this port: {e}")
                continue
            if k not in nt.params:
                known = [*nt.params, *nt.ports]
                close = difflib.get_close_matches(k, known, 1)
                self.fail(el, f"{where}.{k}", f"{nt.tag} has no parameter {k!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                          + f"; it takes: {', '.join(known) or 'nothing'}")
            try:
                _convert(v, nt.params[k].type)
            except ValueError as e:
                self.fail(el, f"{where}.{k}", f"{v!r}: {e}")
        for k, p in nt.params.items():
            if p.required and k not in el.attrib:
                self.fail(el, f"{where}.{k}", f"required parameter of {nt.tag} is missing")
        for k, port in nt.ports.items():
            if k not in el.attrib and port.key:
                name = port.key.lstrip("/")
                el.set(k, "{" + name + "}")
                keys.add(name)


def check_tree(src: TreeSource, overrides: dict[str, Any] | None = None) -> TreeSource:
    """Validate against the palette and prepare for building (in place); raises `SpecError`."""
    _Checker(src, dict(overrides or {})).run()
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
        raise SpecError(src.path, None, None, f"cannot build the tree: {cause}") from None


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
    root = ET.Element("root", BTCPP_format="4", main_tree_to_execute=src.main_id if src.main_id != "__main__" else (src.name or "main"))
    for bt_id, bt in src.bt_index.items():
        el = ET.fromstring(ET.tostring(bt))
        if bt_id == "__main__":
            el.set("ID", src.name or "main")
        root.append(el)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"
