"""Reading tree files: a YAML tree or a BT.CPP XML file as the element tree both share, with each element's line.

Nothing is checked against the palette here (`loader` does that) but what a file's shape and its ``parameters:``
must be. Both formats end as a `TreeSource`: BehaviorTree elements by ID plus where each came from.
"""

from __future__ import annotations

import difflib
import typing
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal
from xml.parsers import expat

from pydantic import ConfigDict, TypeAdapter, ValidationError

from ..shipped import TREE_SUFFIXES, resolve, trees
from ..specfile import MAX_DEPTH, Setting, SpecError, read_text, read_yaml
from ..tree_parameters import PARAMETERS

TREE_KEYS = ("name", "description", "parameters", "root", "subtrees", "based_on")
MAIN_ID = "__main__"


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


def scalar(v: Any) -> str:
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
            el.set(str(k), scalar(v))
    for v, p in kids:
        el.append(_yaml_node(src, v, p, lines, f"{where}/{el.get('name', tag)}"))
    return el


def read_yaml_tree(path: Path, _seen: tuple[Path, ...] = ()) -> TreeSource:
    data, lines = read_yaml(path)
    if not isinstance(data, dict):
        raise SpecError(path, 1, None, "a tree file must be a mapping with a root node")
    for k in data:
        if k not in TREE_KEYS:
            raise SpecError(path, lines.get((k,)), str(k), f"unknown field (fields: {', '.join(TREE_KEYS)})")
    settings = _tree_parameters(path, data.get("parameters"), lines)
    for k in ("name", "description"):
        if k in data and not isinstance(data[k], (str, int, float)):
            raise SpecError(path, lines.get((k,)), k, "must be a single line of text")
    if "based_on" in data:
        return _derived_tree(path, data, lines, settings, _seen)
    if "root" not in data:
        raise SpecError(path, 1, "root", "required field is missing")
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


def _derived_tree(path: Path, data: dict, lines: dict, settings: dict[str, Setting],
                  seen: tuple[Path, ...]) -> TreeSource:
    """A tree ``based_on`` another (a built-in name, or a YAML path relative to this file): that tree's nodes and
    parameters, with this file's ``parameters:`` over them, and its own name and description. A variant that
    differs in a value is then one line, not a copy of the tree."""
    for k in ("root", "subtrees"):
        if k in data:
            raise SpecError(path, lines.get((k,)), k, "a tree based_on another takes that tree's nodes: give only "
                            "parameters")
    base_name = data["based_on"]
    line = lines.get(("based_on",))
    if not isinstance(base_name, str) or not base_name.strip():
        raise SpecError(path, line, "based_on", "must name a tree: a built-in one or a path")
    local = path.parent / base_name
    base_path = local if local.is_file() else find_tree(base_name)
    if base_path.suffix.lower() not in (".yaml", ".yml"):
        raise SpecError(path, line, "based_on", f"{base_name!r} is not a YAML tree")
    if base_path.resolve() in seen or base_path.resolve() == path.resolve():
        raise SpecError(path, line, "based_on", f"{base_name!r} is based on this tree in turn: a circle")
    base = read_yaml_tree(base_path, (*seen, path.resolve()))
    return TreeSource(base.path, base.main_id, base.bt_index, base.lines, {**base.parameters, **settings},
                      str(data.get("name", path.stem)), str(data.get("description", base.description)))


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
            convert(scalar(v), PARAMETERS[k].annotated)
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


_ADAPTERS: dict[int, TypeAdapter] = {}
_FINITE = ConfigDict(allow_inf_nan=False)


def convert(value: str, tp: Any) -> Any:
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
