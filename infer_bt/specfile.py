"""Reading the files a user hands the project: missions, trees and configs (YAML, into pydantic models) and the
JSON files the project wrote (calibrations, summaries, manifests), each bounded and with errors that name the file,
the line and the field.

Every user-facing YAML file goes through `read_yaml` (the core schema of `yaml_core_schema`), so a bad file always
yields one line like ``missions/x.yaml:12: legs.1.end_m: Input should be greater than 0`` and never a traceback;
every file is read by `read_capped` (regular files only, with a size cap).
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator

from .yaml_core_schema import CoreLoader

M = TypeVar("M", bound=BaseModel)


@dataclass(frozen=True)
class Setting:
    """A tree parameter's value and where it was set: the tree's ``parameters:`` or a mission's section."""

    value: Any
    path: str
    line: int | None
    field: str
    source: str  # "tree" | "mission"

    def error(self, message: str) -> SpecError:
        return SpecError(self.path, self.line, self.field, message)


# Limits a hand-written file never reaches; past them the file is refused before anything is built from it, so a
# malicious or generated file cannot exhaust the stack (deep nesting, recursive aliases), memory (alias bombs) or time
# (millions of tiny values: the parser's events are counted before any node is composed).
MAX_DEPTH = 64
MAX_ALIASES = 256
MAX_NODES = 200_000
MAX_EVENTS = 100_000
MAX_BYTES = 4_000_000

# What YAML allows in a stream (its printable set); anything else is refused at its line before the parser sees it.
_UNPRINTABLE = re.compile("[^\t\n\r\x20-\x7e\x85\xa0-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
# What must not reach a terminal raw: C0 and C1 controls (NUL, ESC and its sequences), DEL, line and bidi overrides.
_CONTROL = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u2028\u2029\u202a-\u202e\u2066-\u2069]")


def printable(text: object) -> str:
    """``text`` with control characters escaped (``\\x1b``, ``\\x00``, ``\\u202e``): a file name or a value read from
    a file is shown as what it is, never obeyed by the terminal."""
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), str(text))


class SpecError(Exception):
    """A bad input file: ``file:line: field: message``, printed with control characters escaped."""

    def __init__(self, path: str | Path, line: int | None, field: str | None, message: str):
        self.path, self.line, self.field, self.message = str(path), line, field, message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(printable(f"{where}: {field + ': ' if field else ''}{message}"))


def finite_number(x: object) -> bool:
    """A real number a file may hold: an int or float, not a boolean, finite."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def stat_or_none(path: str | Path) -> os.stat_result | None:
    """``os.stat`` (following links), or None where there is nothing to stat: missing, a name too long to exist, a
    dangling link, a folder we may not enter."""
    try:
        return os.stat(path)
    except (OSError, ValueError):  # ValueError: an embedded NUL
        return None


def read_capped(path: str | Path, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``. A FIFO, a device or a socket is refused without being
    opened for a blocking read (``/dev/zero`` is never read from, a FIFO never waited on).

    Raises:
        ValueError: naming what is wrong (missing, a folder, not a regular file, too large, unreadable).
    """
    st = stat_or_none(path)
    if st is None:
        raise ValueError("no such file")
    if stat.S_ISDIR(st.st_mode):
        raise ValueError("is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError("is not a regular file (a pipe, a device or a socket); refusing to read it")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise ValueError(f"cannot read: {e.strerror or e}") from None
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # replaced between the stat and the open
            raise ValueError("is not a regular file; refusing to read it")
        try:
            data = f.read(max_bytes + 1)
        except OSError as e:
            raise ValueError(f"cannot read: {e.strerror or e}") from None
    if len(data) > max_bytes:
        raise ValueError(f"larger than {max_bytes:,} bytes; refusing to read it")
    return data


MAX_JSON_DEPTH = 32  # the deepest JSON the project writes (band.json) nests 6 deep
MAX_NUMBER_CHARS = 64
_JSON_STRINGS = re.compile(rb'"(?:[^"\\]|\\.)*"')


def _json_number(text: str) -> float:
    if len(text) > MAX_NUMBER_CHARS:
        raise ValueError(f"a number written with {len(text)} characters")
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(f"{text} is not a finite number")
    return x


def _json_integer(text: str) -> int:
    if len(text) > MAX_NUMBER_CHARS:
        raise ValueError(f"an integer of {len(text)} digits")
    return int(text)


def _json_constant(name: str) -> Any:
    raise ValueError(f"holds {name}: only finite numbers are allowed")


def _json_depth(bare: bytes, block: int = 1 << 22) -> int:
    """The deepest bracket nesting of JSON text whose strings were blanked, block by block (bounded memory)."""
    deepest = depth = 0
    for i in range(0, len(bare), block):
        c = np.frombuffer(bare[i : i + block], np.uint8)
        step = ((c == 91) | (c == 123)).astype(np.int8) - ((c == 93) | (c == 125)).astype(np.int8)  # [{ and ]}
        levels = np.cumsum(step, dtype=np.int64) + depth
        deepest, depth = max(deepest, int(levels.max())), int(levels[-1])
    return deepest


def read_json(path: str | Path, max_bytes: int) -> Any:
    """A JSON file the project wrote (a calibration, a run summary), parsed with bounds: a regular file of at most
    ``max_bytes``, nested at most `MAX_JSON_DEPTH` deep, every number finite and short (no NaN or Infinity, not
    even as ``1e400``). ValueError naming what is wrong, never RecursionError, OverflowError or a hang."""
    data = read_capped(path, max_bytes)
    if _json_depth(_JSON_STRINGS.sub(b'""', data)) > MAX_JSON_DEPTH:  # brackets inside strings do not nest
        raise ValueError(f"nested deeper than {MAX_JSON_DEPTH} levels")
    try:
        return json.loads(data.decode("utf-8"), parse_float=_json_number, parse_int=_json_integer,
                          parse_constant=_json_constant)
    except UnicodeDecodeError as e:
        raise ValueError(f"not UTF-8 text (byte {e.start})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"not valid JSON (line {e.lineno}: {e.msg})") from None
    except RecursionError:
        raise ValueError(f"nested deeper than {MAX_JSON_DEPTH} levels") from None


def decode_text(path: Path, data: bytes) -> str:
    """A file's bytes as UTF-8 text; `SpecError` naming the line of the first byte that is not."""
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise SpecError(path, 1, None, "the file is UTF-16; save it as UTF-8")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise SpecError(path, data[: e.start].count(b"\n") + 1, None, f"not UTF-8 text (byte {e.start})") from None
    nul = text.find("\0")
    if nul >= 0:
        raise SpecError(path, text[:nul].count("\n") + 1, None, "a NUL character: this is not a text file")
    return text


def read_text(path: str | Path) -> str:
    """Read a user's text file: `SpecError` when it cannot be read, is not a regular file, is too large, or is not
    UTF-8 text."""
    path = Path(path)
    try:
        data = read_capped(path, MAX_BYTES)
    except ValueError as e:
        raise SpecError(path, None, None, str(e)) from None
    return decode_text(path, data)


def _check_characters(path: Path, text: str) -> None:
    """Refuse a character YAML does not allow in a stream (a raw control character, U+FFFE/U+FFFF) at its line."""
    bad = _UNPRINTABLE.search(text)
    if bad:
        char = bad.group()
        raise SpecError(path, text[: bad.start()].count("\n") + 1, None,
                        f"the character {char.encode('unicode_escape').decode('ascii')} (U+{ord(char):04X}) is not "
                        "allowed in a YAML file; write it as an escape inside double quotes")


def _check_events(path: Path, text: str) -> None:
    """Depth, alias and value counts from the parser's event stream (flat, no recursion), before composing."""
    depth = aliases = 0
    for n, ev in enumerate(yaml.parse(text, Loader=CoreLoader)):
        if n > MAX_EVENTS:
            raise SpecError(path, ev.start_mark.line + 1, None, f"more than {MAX_EVENTS:,} values: not a mission or "
                            "tree file")
        if isinstance(ev, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_DEPTH:
                raise SpecError(path, ev.start_mark.line + 1, None, f"nested deeper than {MAX_DEPTH} levels")
        elif isinstance(ev, yaml.CollectionEndEvent):
            depth -= 1
        elif isinstance(ev, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_ALIASES:
                raise SpecError(path, ev.start_mark.line + 1, None, f"more than {MAX_ALIASES} aliases (*name)")


def _check_graph(path: Path, root: yaml.Node) -> None:
    """Refuse a recursive alias or a document that aliases expand past `MAX_NODES` (iteratively, memoised by node)."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        kids = [x for kv in node.value for x in kv] if isinstance(node, yaml.MappingNode) else \
            list(node.value) if isinstance(node, yaml.SequenceNode) else []
        if done:
            on_path.discard(key)
            size[key] = 1 + sum(size[id(k)] for k in kids)
            if size[key] > MAX_NODES:
                raise SpecError(path, node.start_mark.line + 1, None,
                                f"aliases expand this document past {MAX_NODES} values")
            continue
        if key in size:
            continue
        if key in on_path:
            raise SpecError(path, node.start_mark.line + 1, None, "a recursive alias (an anchor used inside itself)")
        on_path.add(key)
        stack.append((node, True))
        for k in kids:
            if id(k) in on_path:
                raise SpecError(path, k.start_mark.line + 1, None, "a recursive alias (an anchor used inside itself)")
            if id(k) not in size:
                stack.append((k, False))


def _line_map(path: Path, root: yaml.Node) -> dict[tuple, int]:
    """Map every key path in a composed YAML document to its 1-based line (a key's own line, not its value's);
    a key given twice in one mapping is an error (YAML would silently keep the last)."""
    out: dict[tuple, int] = {}
    stack: list[tuple[yaml.Node, tuple]] = [(root, ())]
    while stack:
        node, at = stack.pop()
        out.setdefault(at, node.start_mark.line + 1)
        if isinstance(node, yaml.MappingNode):
            seen: set = set()
            for k, v in node.value:
                if k.tag == "tag:yaml.org,2002:merge":  # `<<: *base`: its keys are the alias's
                    stack.append((v, at))
                    continue
                key = k.value if isinstance(k, yaml.ScalarNode) else id(k)
                if key in seen:
                    raise SpecError(path, k.start_mark.line + 1, ".".join(map(str, at + (key,))), "the key is given twice")
                seen.add(key)
                out[at + (key,)] = k.start_mark.line + 1
                stack.append((v, at + (key,)))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                stack.append((v, at + (i,)))
    return out


def read_yaml(path: str | Path) -> tuple[Any, dict[tuple, int]]:
    """Parse a YAML file by the core schema (`yaml_core_schema`); returns the data and its key-path → line map.
    Every problem, the parser's and the scalars' own included, is a `SpecError` at its line."""
    path = Path(path)
    text = read_text(path)
    _check_characters(path, text)
    try:
        _check_events(path, text)
        loader = CoreLoader(text)
        try:
            node = loader.get_single_node()
            if node is None:
                raise SpecError(path, 1, None, "the file is empty")
            _check_graph(path, node)
            lines = _line_map(path, node)
            data = loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        what = "YAML" if isinstance(e, yaml.constructor.ConstructorError) else "YAML syntax"
        raise SpecError(path, mark.line + 1 if mark else None, None, f"{what}: {e.problem or e}") from None
    except yaml.reader.ReaderError as e:
        raise SpecError(path, text[: max(e.position, 0)].count("\n") + 1, None, f"YAML: {e.reason}") from None
    except yaml.YAMLError as e:
        raise SpecError(path, None, None, f"YAML: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    except RecursionError:
        raise SpecError(path, None, None, f"nested deeper than {MAX_DEPTH} levels") from None
    return data, lines


def _scalar_types(tp: Any) -> list:
    """The alternatives of an annotation (``float | None`` → [float, NoneType]), Annotated and Optional unwrapped."""
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _scalar_types(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType):
        return [t for a in typing.get_args(tp) for t in _scalar_types(a)]
    return [tp]


def _check_strict(value: Any, tp: Any) -> None:
    """ValueError when a YAML scalar is of the wrong kind for ``tp``: pydantic would read ``true`` as 1 for a number,
    and 1, ``"yes"`` or ``"on"`` as true for a flag; a file means what it says or is refused."""
    kinds = _scalar_types(tp)
    numeric = any(k in (int, float) for k in kinds)
    if isinstance(value, bool):
        if numeric and bool not in kinds:
            raise ValueError("expected a number, not true/false")
    elif bool in kinds and str not in kinds and not numeric and value is not None:
        raise ValueError("expected true or false")
    if isinstance(value, (list, tuple)):
        for k in kinds:
            if typing.get_origin(k) in (list, tuple):
                for item, item_tp in zip(value, typing.get_args(k) * (len(value) if typing.get_origin(k) is list else 1)):
                    if item_tp is not Ellipsis:
                        _check_strict(item, item_tp)


class SpecModel(BaseModel):
    """The base of every file schema: unknown keys are errors, numbers are finite, and scalars are of their field's
    kind (never a boolean for a number, nor a number or a word for a boolean)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _strict_scalars(cls, value: Any, info: ValidationInfo) -> Any:
        if info.field_name is not None:
            _check_strict(value, cls.model_fields[info.field_name].annotation)
        return value


def validate(model: type[M], data: Any, path: str | Path, lines: dict[tuple, int]) -> M:
    """Validate ``data`` against ``model``; the first error becomes a `SpecError` at the closest known line."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = tuple(x for x in err["loc"] if not (isinstance(x, str) and x.startswith("function-")))
        line = None
        for n in range(len(loc), -1, -1):
            if loc[:n] in lines:
                line = lines[loc[:n]]
                break
        field = ".".join(str(x) for x in loc) or None
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown field"
        elif err["type"] == "missing":
            msg = "required field is missing"
        raise SpecError(path, line, field, msg.replace("Value error, ", "")) from None


def load_spec(model: type[M], path: str | Path) -> M:
    """Read and validate a YAML file."""
    data, lines = read_yaml(path)
    return validate(model, data, path, lines)


