"""Loading YAML files into pydantic models with errors that name the file, the line and the field.

Every user-facing file (missions, worlds, later trees) goes through `load_spec`, so a bad file always yields one
line like ``missions/x.yaml:12: legs.1.end_m: Input should be greater than 0`` and never a traceback.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


class SpecError(Exception):
    """A bad input file: ``file:line: field: message``."""

    def __init__(self, path: str | Path, line: int | None, field: str | None, message: str):
        self.path, self.line, self.field, self.message = str(path), line, field, message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {field + ': ' if field else ''}{message}")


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
# malicious or generated file cannot exhaust the stack (deep nesting, recursive aliases) or memory (alias bombs).
MAX_DEPTH = 64
MAX_ALIASES = 256
MAX_NODES = 200_000
MAX_BYTES = 4_000_000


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
    """Read a user's text file: `SpecError` when it cannot be read, is too large, or is not UTF-8 text."""
    path = Path(path)
    try:
        if path.is_dir():
            raise SpecError(path, None, None, "is a folder, not a file")
        with open(path, "rb") as f:
            data = f.read(MAX_BYTES + 1)
    except OSError as e:
        raise SpecError(path, None, None, f"cannot read: {e.strerror or e}") from None
    if len(data) > MAX_BYTES:
        raise SpecError(path, None, None, f"larger than {MAX_BYTES // 1_000_000} MB: not a mission or tree file")
    return decode_text(path, data)


def _check_events(path: Path, text: str) -> None:
    """Depth and alias counts from the parser's event stream (flat, no recursion), before composing."""
    depth = aliases = 0
    for ev in yaml.parse(text, Loader=yaml.SafeLoader):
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
    """Parse a YAML file; returns the data and its key-path → line map. Every problem is a `SpecError`."""
    path = Path(path)
    text = read_text(path)
    loader = yaml.SafeLoader(text)
    try:
        _check_events(path, text)
        node = loader.get_single_node()
        if node is None:
            raise SpecError(path, 1, None, "the file is empty")
        _check_graph(path, node)
        lines = _line_map(path, node)
        data = loader.construct_document(node)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        raise SpecError(path, mark.line + 1 if mark else None, None, f"YAML syntax: {e.problem or e}") from None
    except yaml.YAMLError as e:
        raise SpecError(path, None, None, f"YAML: {e}") from None
    except RecursionError:
        raise SpecError(path, None, None, f"nested deeper than {MAX_DEPTH} levels") from None
    finally:
        loader.dispose()
    return data, lines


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


def check_output(path: str | Path, option: str, inputs: tuple[str | Path, ...] = ()) -> Path:
    """Check, before any work starts, that ``path`` can be written as a regular file and is none of ``inputs``.

    Raises:
        SpecError: naming ``option`` (``--json``, ``--out`` …): the path is a folder, a device or other non-regular
            file, one of the inputs, or its folder cannot be created or written.
    """
    path = Path(path)
    if path.exists() or path.is_symlink():
        if path.is_dir():
            raise SpecError(path, None, option, "is a folder; give a file path")
        if not path.is_file():
            raise SpecError(path, None, option, "is not a regular file (a device, a pipe or a socket); refusing to replace it")
        for i in inputs:
            if Path(i).exists() and os.path.samefile(path, i):
                raise SpecError(path, None, option, f"is an input of this command ({i}); refusing to overwrite it")
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise SpecError(path, None, option, f"cannot write there: {e.strerror or e}") from None
    return path


def write_atomic(path: str | Path, data: bytes | str) -> None:
    """Write a file so readers see either the old or the whole new content, never a partial one. Only regular files
    are replaced: a device, pipe or folder at ``path`` is an `OSError`, left as it was."""
    path = Path(path)
    if path.exists() and not path.is_file():
        raise IsADirectoryError(f"{path} is not a regular file; refusing to replace it") if path.is_dir() else \
            OSError(f"{path} is not a regular file; refusing to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; the result should read like any other file
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
