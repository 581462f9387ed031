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
from pydantic import ConfigDict, TypeAdapter, ValidationError

from ..shipped import TREE_SUFFIXES, resolve, trees
from ..specfile import MAX_DEPTH, Setting, SpecError, read_text, read_yaml
from ..tree_parameters import PARAMETERS
from .palette import PALETTE, NodeType, node_registry
from .services import Services

SUBTREE_TAGS = ("SubTree", "SubTreePlus")
TREE_KEYS = ("name", "description", "parameters", "root", "subtrees")
MAIN_ID = "__main__"
MAX_NODES = 5000  # nodes in the built tree, subtrees expanded: far above any real tree, far below a hang


@dataclass
class TreeSource:
    """A parsed, not yet validated tree file: BehaviorTree elements plus where each element came from."""

    path: Path
    main_id: str
    bt_index: dict[str, ET.Element]
    lines: dict[int, int] = field(default_factory=dict)  # id(element) -> line
    parameters: dict[str, Setting] = field(default_factory=dict)
    name: str = ""
    description: str = ""
    warnings: list[str] = field(default_factory=list)  # file:line: message, filled by check_tree
    effective: dict[str, Setting] = field(default_factory=dict)  # the parameters after a mission's overrides


def find_tree(name_or_path: str | Path) -> Path:
    """A tree file: a path (it always wins), or the name of a built-in tree (``infer``, ``infer_blind``, ``il_only``)."""
    p = resolve(name_or_path, "tree", TREE_SUFFIXES)
    if p is None:
        raise SpecError(name_or_path, None, None, f"no tree named {str(name_or_path)!r} "
                        f"(built-in: {', '.join(trees()) or 'none'}; or give a .yaml/.xml path)")
    return p


# --- reading --------------------------------------------------------------------------------------------------
def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def _yaml_node(src: TreeSource, data: Any, path: tuple, lines: dict, where: str) -> ET.Element:
    line = lines.get(path)
    body: Any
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
    settings = _tree_parameters(path, data.get("parameters"), lines)
    for k in ("name", "description"):
        if k in data and not isinstance(data[k], (str, int, float)):
            raise SpecError(path, lines.get((k,)), k, "must be a single line of text")
    src = TreeSource(path, MAIN_ID, {}, parameters=settings, name=str(data.get("name", path.stem)),
                     description=str(data.get("description", "")))
    subtrees = data.get("subtrees") or {}
    if not isinstance(subtrees, dict):
        raise SpecError(path, lines.get(("subtrees",)), "subtrees", "must map subtree IDs to nodes")
    for k in subtrees:
        if str(k) == MAIN_ID or not str(k).strip():
            raise SpecError(path, lines.get(("subtrees", k)), f"subtrees.{k}", f"{str(k)!r} is not a usable subtree ID "
                            f"({MAIN_ID} is the root's)")
    for bt_id, node, key in [(MAIN_ID, data["root"], ("root",))] + [(str(k), v, ("subtrees", k)) for k, v in subtrees.items()]:
        bt = ET.Element("BehaviorTree", ID=bt_id)
        bt.append(_yaml_node(src, node, key, lines, bt_id if bt_id != MAIN_ID else "root"))
        src.bt_index[bt_id] = bt
    return src


def _tree_parameters(path: Path, params: Any, lines: dict) -> dict[str, Setting]:
    """A YAML tree's ``parameters:``: a list of the tunables it exposes (`tree_parameters.PARAMETERS`), each a name
    (its declared default) or ``name: value`` (the tree's own value); or a mapping of names to values. A tunable's
    value is checked against its range here; a name that is no tunable is the tree's own, used as ``$name`` (in
    the mapping form only)."""
    if params is None:
        return {}
    if isinstance(params, list):
        out = {}
        for i, item in enumerate(params):
            line = lines.get(("parameters", i))
            k, v = (next(iter(item.items())) if isinstance(item, dict) and len(item) == 1 else (item, None))
            if not isinstance(k, str) or k not in PARAMETERS:
                close = difflib.get_close_matches(str(k), list(PARAMETERS), 1)
                raise SpecError(path, line, f"parameters[{i}]", f"{k!r} is not a tunable" + (
                    f" (did you mean {close[0]!r}?)" if close else "") + "; `infer-bt nodes` lists them, or give the "
                    "tree's own parameters as a mapping NAME: VALUE")
            out[k] = _tree_value(path, k, PARAMETERS[k].default if v is None else v, line)
        return out
    if not isinstance(params, dict):
        raise SpecError(path, lines.get(("parameters",)), "parameters",
                        "must list tunables (NAME or NAME: VALUE), or map names to single values")
    return {k: _tree_value(path, k, v, lines.get(("parameters", k))) for k, v in params.items()}


def _tree_value(path: Path, k: Any, v: Any, line: int | None) -> Setting:
    where = f"parameters.{k}"
    if not isinstance(k, str) or not k.isidentifier():
        raise SpecError(path, line, where, f"{k!r} is not a valid parameter name")
    if isinstance(v, (dict, list)) or v is None:
        raise SpecError(path, line, where, "must be a single value (a number, true/false or a word)")
    if k in PARAMETERS:
        try:
            _convert(_scalar(v), PARAMETERS[k].annotated)
        except ValueError as e:
            raise SpecError(path, line, where, f"{v!r}: {e} ({PARAMETERS[k].range_text()})") from None
    return Setting(v, str(path), line, where, "tree")


def read_xml_tree(path: Path) -> TreeSource:
    """Parse BT.CPP XML keeping each element's line (ElementTree drops them)."""
    text = read_text(path)
    lines: dict[int, int] = {}
    stack: list[ET.Element] = []
    top: list[ET.Element] = []
    parser = expat.ParserCreate()

    def start(tag: str, attrs: dict) -> None:
        if len(stack) >= MAX_DEPTH:
            raise SpecError(path, parser.CurrentLineNumber, tag, f"nested deeper than {MAX_DEPTH} levels")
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
    if not top:
        raise SpecError(path, 1, None, "no XML element")
    root = top[0]
    bts = [el for el in root if el.tag == "BehaviorTree"] if root.tag != "BehaviorTree" else [root]
    if not bts:
        raise SpecError(path, lines[id(root)], None, "no <BehaviorTree> element")
    for bt in bts:
        if "ID" not in bt.attrib:
            raise SpecError(path, lines[id(bt)], "BehaviorTree", "ID attribute is missing")
        if bt.get("ID") == MAIN_ID or not bt.get("ID", "").strip():
            raise SpecError(path, lines[id(bt)], "BehaviorTree.ID", f"{bt.get('ID')!r} is not a usable tree ID")
        kids = list(bt)
        if len(kids) != 1:
            raise SpecError(path, lines[id(bt)], bt.get("ID"), f"a BehaviorTree has exactly one root node, found {len(kids)}")
    index: dict[str, ET.Element] = {}
    for bt in bts:
        if bt.get("ID") in index:
            raise SpecError(path, lines[id(bt)], "BehaviorTree.ID", f"two trees have the ID {bt.get('ID')!r}")
        index[str(bt.get("ID"))] = bt
    main = root.get("main_tree_to_execute") or bts[0].get("ID")
    if main not in index:
        raise SpecError(path, lines[id(root)], "main_tree_to_execute", f"no BehaviorTree with ID {main!r}")
    # XML has no parameters block: every tunable is exposed at its declared default, so `$name` works in attributes,
    # a node that leaves a tunable's parameter out follows it, and a mission's recovery section overrides it
    exposed = {k: Setting(p.default, str(path), None, f"parameters.{k}", "default") for k, p in PARAMETERS.items()}
    return TreeSource(path, main, index, lines, parameters=exposed, name=path.stem)


def read_tree(path: str | Path) -> TreeSource:
    path = Path(path)
    return read_xml_tree(path) if path.suffix == ".xml" else read_yaml_tree(path)


# --- checking -------------------------------------------------------------------------------------------------
_ADAPTERS: dict[int, TypeAdapter] = {}
_FINITE = ConfigDict(allow_inf_nan=False)


def _convert(value: str, tp: Any) -> Any:
    """A string parameter as ``tp`` (an annotated, range-checked type or a plain one); ValueError when it is not."""
    if tp is str:
        return value
    if tp is bool or (typing.get_origin(tp) is Literal):  # pydantic would take yes/on/1: keep the files explicit
        allowed = typing.get_args(tp) if tp is not bool else ("true", "false")
        if value.lower() not in allowed if tp is bool else value not in allowed:
            raise ValueError(f"expected one of {', '.join(map(str, allowed))}")
        return value.lower() == "true" if tp is bool else value
    adapter = _ADAPTERS.get(id(tp))
    if adapter is None:
        adapter = _ADAPTERS[id(tp)] = TypeAdapter(tp, config=_FINITE)
    try:
        return adapter.validate_python(value)
    except ValidationError as e:
        err = e.errors()[0]
        raise ValueError(err["msg"].replace("Input should be", "expected").replace("Value error, ", "")) from None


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
            v = _scalar(setting.value)
            el.set(k, v)
        if tp is None:
            return v
        try:
            return _convert(v, tp)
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
                    el.set(k, _scalar(p.default))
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
