"""A generated fuzz of mission, tree and BT.CPP XML files through `infer-bt validate`: whatever the mutation, the
answer is ok (exit 0) or one line per bad file naming it (exit 2) — never a traceback, an internal error or a hang."""

from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from infer_bt.bt.loader import check_tree, to_xml
from infer_bt.bt.tree_source import read_tree

ROOT = Path(__file__).resolve().parents[1]
SOURCES = {p.name: p.read_text() for p in sorted((ROOT / "missions").glob("*.yaml")) + sorted((ROOT / "trees").glob("*.yaml"))}
SOURCES["infer.xml"] = to_xml(check_tree(read_tree(ROOT / "trees/infer.yaml")))
JUNK = st.sampled_from([0, -1, -7, 1e-9, 1e12, float("nan"), float("inf"), "abc", "[/]", ":100:", "$x", "$n_consecutive",
                        None, True, [], {}, [1, [2]], {"a": {"b": 1}}, "", "{key}", 2**40, "__main__", "Perceive",
                        "RotateLeft", "1e400"])
SNIPPETS = st.sampled_from(["\x00", "\xff", ":", "[", "]", "&a ", "*a", "{", "- ", "\n  x: 1\n", "\t", "!!python/name:os.system",
                            "<", "/>", "</Sequence>", '="', "<<: *a\n", "\n---\n", "%YAML 1.1\n"])
KEYS = st.sampled_from(["zz", "name", "seed", "root", "tree", "policy", "recovery", "detection", "subtrees", "parameters",
                        "children", "child", "memory", "__main__", "window", "rotate_deg"])


def mutate_data(d, draw):
    """Replace, drop or add one value somewhere in the parsed document."""
    node, depth = d, 0
    while isinstance(node, (dict, list)) and node and depth < 10:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        k = draw(st.sampled_from(keys))
        action = draw(st.sampled_from(["descend", "descend", "replace", "drop", "add"]))
        if action == "descend" and isinstance(node[k], (dict, list)) and node[k]:
            node, depth = node[k], depth + 1
            continue
        if action == "drop":
            del node[k]
        elif action == "add":
            if isinstance(node, dict):
                node[draw(KEYS)] = draw(JUNK)
            else:
                node.append(draw(JUNK))
        else:
            node[k] = draw(JUNK)
        return d
    return draw(JUNK)


@st.composite
def broken_files(draw):
    name = draw(st.sampled_from(sorted(SOURCES)))
    text = SOURCES[name]
    for _ in range(draw(st.integers(1, 3))):
        how = draw(st.sampled_from(["data", "data", "insert", "cut", "duplicate"]))
        if how == "data" and not name.endswith(".xml"):
            try:
                data = yaml.safe_load(text)
            except yaml.YAMLError:
                continue
            text = yaml.safe_dump(mutate_data(data, draw), sort_keys=False, allow_unicode=True)
        elif how == "insert":
            i = draw(st.integers(0, len(text)))
            text = text[:i] + draw(SNIPPETS) + text[i:]
        elif how == "cut" and len(text) > 2:
            i = draw(st.integers(0, len(text) - 1))
            text = text[:i] + text[i + draw(st.integers(1, 40)):]
        else:
            lines = text.splitlines(keepends=True)
            i = draw(st.integers(0, len(lines) - 1))
            lines.insert(draw(st.integers(0, len(lines))), lines[i])
            text = "".join(lines)
    return name, text


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(case=broken_files())
def test_validate_never_crashes_on_a_mutated_file(tmp_path_factory, run_cli, case):
    name, text = case
    p = tmp_path_factory.mktemp("fuzz") / name
    p.write_text(text, encoding="utf-8", errors="surrogateescape")
    code, out, err = run_cli("validate", p)
    lines = [x for x in err.splitlines() if x.strip() and ": warning: " not in x]
    assert code in (0, 2), err
    assert "Traceback" not in err and "internal error" not in err, err
    if code == 2:
        assert len(lines) == 1 and lines[0].startswith(str(p)), err
    else:
        assert not lines and f"{p}: ok" in out, (out, err)


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_the_unmutated_sources_are_valid(tmp_path, run_cli, name):
    p = tmp_path / name
    p.write_text(SOURCES[name])
    code, out, err = run_cli("validate", p)
    assert code == 0 and not err.strip(), err
