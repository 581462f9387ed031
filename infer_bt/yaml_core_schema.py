"""A YAML loader with the YAML 1.2 core schema and strict scalars, for every file a user hands the project.

PyYAML resolves plain scalars by YAML 1.1: ``yes`` and ``on`` are booleans, ``1:30`` is the integer 90, ``2024-02-30`` is
a date (and an impossible one raises a ``ValueError`` from ``datetime``), and explicit tags such as ``!!int 0x`` or
``!!bool maybe`` fail inside their constructors with ``ValueError``, ``KeyError`` or ``IndexError``. None of that
belongs in a mission or a tree. This loader resolves by the 1.2 core schema (null, true/false, decimal / 0o / 0x
integers, decimal floats with ``.inf`` and ``.nan``; everything else is a string), constructs only those types plus
strings, lists and mappings, and reports every other tag or a malformed body as a
`yaml.constructor.ConstructorError` at its node, which `specfile.read_yaml` turns into ``file:line: message``.
"""

from __future__ import annotations

import re

import yaml
from yaml.constructor import ConstructorError, SafeConstructor
from yaml.resolver import BaseResolver

MAX_INT_DIGITS = 40  # a mission's largest integer is a 10-digit seed; Python refuses to read past 4,300 digits

TAG = "tag:yaml.org,2002:"
NULL = re.compile(r"^(?:~|null|Null|NULL|)$")
BOOL = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")
INT = re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$")
FLOAT = re.compile(r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$")


class CoreResolver(BaseResolver):
    """Plain scalars resolved by the YAML 1.2 core schema (no timestamps, sexagesimals, yes/no or ``=``)."""


for _tag, _regex, _first in (
    ("null", NULL, ["~", "n", "N", ""]),
    ("bool", BOOL, list("tTfF")),
    ("int", INT, list("-+0123456789")),  # before float: "1" is an integer
    ("float", FLOAT, list("-+0123456789.")),
    ("merge", re.compile(r"^(?:<<)$"), ["<"]),
):
    CoreResolver.add_implicit_resolver(TAG + _tag, _regex, _first)


def _scalar(loader: SafeConstructor, node: yaml.Node, pattern: re.Pattern, what: str) -> str:
    if not isinstance(node, yaml.ScalarNode):
        raise ConstructorError(None, None, f"{node.tag} needs a single value, not a list or mapping", node.start_mark)
    value = str(loader.construct_scalar(node))
    if not pattern.match(value):
        raise ConstructorError(None, None, f"{value[:40]!r} is not {what}", node.start_mark)
    return value


class CoreConstructor(SafeConstructor):
    """Builds null, booleans, integers, floats, strings, lists and mappings; any other tag is refused at its node."""

    yaml_constructors: dict = {}

    def construct_core_null(self, node: yaml.Node) -> None:
        _scalar(self, node, NULL, "null")
        return None

    def construct_core_bool(self, node: yaml.Node) -> bool:
        return _scalar(self, node, BOOL, "true or false").lower() == "true"

    def construct_core_int(self, node: yaml.Node) -> int:
        value = _scalar(self, node, INT, "an integer (decimal, 0o octal or 0x hex)")
        digits = value.lstrip("+-")
        if len(digits) > MAX_INT_DIGITS:
            raise ConstructorError(None, None, f"an integer of {len(digits)} digits is far beyond any value here",
                                   node.start_mark)
        if digits[:2] in ("0o", "0x"):
            return int(digits[2:], 8 if digits[1] == "o" else 16)
        return int(value)

    def construct_core_float(self, node: yaml.Node) -> float:
        value = _scalar(self, node, FLOAT, "a number")
        if value.lstrip("+-").lower() in (".inf", ".nan"):
            return float(value.replace(".", "", 1))
        if len(value) > 2 * MAX_INT_DIGITS:
            raise ConstructorError(None, None, f"a number written with {len(value)} characters is far beyond any "
                                   "value here", node.start_mark)
        return float(value)

    def construct_refused(self, node: yaml.Node) -> None:
        tag = node.tag.replace(TAG, "!!")
        raise ConstructorError(None, None, f"the tag {tag} is not used here (values are numbers, true/false, null, "
                               "text, lists and mappings)", node.start_mark)


for _tag, _make in (("null", CoreConstructor.construct_core_null), ("bool", CoreConstructor.construct_core_bool),
                    ("int", CoreConstructor.construct_core_int), ("float", CoreConstructor.construct_core_float),
                    ("str", SafeConstructor.construct_yaml_str), ("seq", SafeConstructor.construct_yaml_seq),
                    ("map", SafeConstructor.construct_yaml_map)):
    CoreConstructor.add_constructor(TAG + _tag, _make)
CoreConstructor.add_constructor(None, CoreConstructor.construct_refused)


try:  # libyaml when PyYAML was built with it: the same events and marks, 15x faster
    from yaml.cyaml import CParser as _Parser
except ImportError:  # pragma: no cover
    _Parser = None


if _Parser is not None:
    class CoreLoader(_Parser, CoreConstructor, CoreResolver):  # type: ignore[misc, valid-type]
        """libyaml's parser with the core schema and strict constructors."""

        def __init__(self, stream: str) -> None:
            _Parser.__init__(self, stream)
            CoreConstructor.__init__(self)
            CoreResolver.__init__(self)
else:  # pragma: no cover - PyYAML without libyaml
    class CoreLoader(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser,  # type: ignore[no-redef]
                     yaml.composer.Composer, CoreConstructor, CoreResolver):
        """PyYAML's pure-Python parser with the core schema and strict constructors."""

        def __init__(self, stream: str) -> None:
            yaml.reader.Reader.__init__(self, stream)
            yaml.scanner.Scanner.__init__(self)
            yaml.parser.Parser.__init__(self)
            yaml.composer.Composer.__init__(self)
            CoreConstructor.__init__(self)
            CoreResolver.__init__(self)


def load_value(text: str) -> object:
    """One small YAML document (a command-line ``KEY=VALUE``'s value) by the same rules; `yaml.YAMLError` if bad."""
    loader = CoreLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()
