"""A second generated fuzz, aimed at what a YAML parser, a terminal and a file system do before any field is checked:
explicit tags with bad bodies, timestamps, sexagesimals, YAML 1.1 booleans, huge integers, control characters, deep
XML, hostile ``--set`` values, and output paths that land on a run's own inputs or the package. Whatever is drawn,
the answer is ok (exit 0) or one line naming the file (exit 2), never an internal error; a boolean is never read
as a number nor a number as a boolean; and no output ever replaces an input or a file of the package."""

import os
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from infer_bt.output_files import package_roots

ROOT = Path(__file__).resolve().parents[1]
MISSION = (ROOT / "missions/nf2_dead_end.yaml").read_text()
FUZZ = settings(deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))

# Fields of nf2_dead_end.yaml (each on its own line there) and the kind of value each wants.
FIELDS = {"seed: 0": "int", "name: nf2_dead_end": "str", "end_m: 25": "float", "t_s: 8.0": "float",
          "n_consecutive: 4": "int"}
NUMBER_FIELDS = [k for k, v in FIELDS.items() if v in ("int", "float")]
HOSTILE = st.one_of(
    st.sampled_from(["!!int 0x", "!!int ''", "!!int '0b'", "!!bool maybe", "!!timestamp nope", "!!float abc",
                     "!!float", "!!int [1]", "!!null x", "!!set {a, b}", "!!binary aGVsbG8=", "!!omap [a: 1]",
                     "!!python/object:os.system x", "!foo 3", "2024-02-30", "2024-02-28", "2001-12-14t21:59:43.10-05:00",
                     "1:30", "190:20:30", "0b1010", "0o17", "0x1F", "1_000", ".inf", "-.inf", ".nan", "1e400", "yes",
                     "no", "on", "off", "y", "n", "~", "'unterminated", "[[[[", "{a: [}", "*undefined", "&a [*a]",
                     "true", "false", "True", "FALSE", "null", "=", "<<: 1"]),
    st.integers(min_value=20, max_value=6000).map(lambda n: "9" * n),
    st.integers(min_value=20, max_value=6000).map(lambda n: "-" + "1" * n),
    st.sampled_from([chr(c) for c in [*range(0, 9), 11, 12, *range(14, 32), 127, 0x85, 0x9B, 0xFFFE, 0xFFFF,
                                      0x202E, 0x2028, 0xD7FF]]).map(lambda c: f"4{c}2"),
)


def contract(code, out, err, path):
    """ok with nothing on stderr, or exit 2 and one line starting with the file; never an internal error."""
    lines = [x for x in err.splitlines() if x.strip() and ": warning: " not in x]
    assert code in (0, 2), err
    assert "Traceback" not in err and "internal error" not in err, err
    if code == 2:
        assert len(lines) == 1 and lines[0].startswith(str(path)), err
        assert "\x1b" not in lines[0] and "\x00" not in lines[0], lines[0]  # control characters escaped
    else:
        assert not lines, err


@settings(FUZZ, max_examples=120)
@given(field=st.sampled_from(sorted(FIELDS)), value=HOSTILE)
def test_hostile_scalars_are_bad_input_at_their_line(tmp_path_factory, run_cli, field, value):
    p = tmp_path_factory.mktemp("scalar") / "m.yaml"
    key = field.split(":")[0]
    p.write_text(MISSION.replace(field, f"{key}: {value}", 1), encoding="utf-8", errors="surrogatepass")
    contract(*run_cli("validate", p), p)


@settings(FUZZ, max_examples=30)
@given(field=st.sampled_from(NUMBER_FIELDS), value=st.sampled_from(["true", "false", "True", "FALSE"]))
def test_a_boolean_is_never_a_number(tmp_path_factory, run_cli, field, value):
    p = tmp_path_factory.mktemp("bool") / "m.yaml"
    p.write_text(MISSION.replace(field, f"{field.split(':')[0]}: {value}", 1))
    code, _, err = run_cli("validate", p)
    line = next(i for i, x in enumerate(MISSION.splitlines(), 1) if field in x)
    assert code == 2 and err.strip().startswith(f"{p}:{line}:") and "not true/false" in err, err


@settings(FUZZ, max_examples=20)
@given(value=st.sampled_from(["1", "0", "2", "yes", "no", "on", "off", "1.0", "'true'"]))
def test_a_number_or_a_word_is_never_a_boolean(tmp_path_factory, run_cli, value):
    p = tmp_path_factory.mktemp("flag") / "m.yaml"
    p.write_text(MISSION.replace("n_consecutive: 4", f"n_consecutive: 4\nrecovery: {{turn_back: {value}}}"))
    code, _, err = run_cli("validate", p)
    assert code == 2 and err.strip().startswith(f"{p}:") and "turn_back" in err, err


@settings(FUZZ, max_examples=40)
@given(depth=st.integers(min_value=70, max_value=3000), tag=st.sampled_from(["Inverter", "Sequence", "Foo", "x"]),
       tail=st.sampled_from(["", "\x01", "&#0;", "<!-- -->", "]]>", "&undefined;"]))
def test_deep_or_damaged_xml_is_one_line(tmp_path_factory, run_cli, depth, tag, tail):
    p = tmp_path_factory.mktemp("xml") / "t.xml"
    body = f"<{tag}>" * depth + f'<Perceive window="3"/>{tail}' + f"</{tag}>" * depth
    p.write_text(f'<root main_tree_to_execute="M">\n<BehaviorTree ID="M">\n{body}\n</BehaviorTree>\n</root>\n')
    code, out, err = run_cli("validate", p)
    assert code == 2, (out, err)
    contract(code, out, err, p)


@settings(FUZZ, max_examples=40)
@given(value=HOSTILE, key=st.sampled_from(["rotate_deg", "t_max_tries", "turn_back", "nope", ""]))
def test_hostile_set_values_are_one_line_naming_the_option(run_cli, value, key):
    # --trees names no tree: a value that is accepted ends at the tree check, so nothing runs either way
    code, _, err = run_cli("eval", "nf2_dead_end", "--seeds", "1", "--trees", "no_such_tree", "--set", f"{key}={value}")
    lines = [x for x in err.splitlines() if x.strip()]
    assert code == 2 and len(lines) == 1 and "internal error" not in err, err
    assert lines[0].startswith("--set") or "no_such_tree" in lines[0], err


@pytest.fixture(scope="module")
def run_inputs(tmp_path_factory):
    """A mission with its own tree file and a model folder (the output check refuses before either is read)."""
    d = tmp_path_factory.mktemp("inputs")
    tree = d / "mytree.yaml"
    shutil.copy(ROOT / "trees/il_only.yaml", tree)
    model = d / "model"
    model.mkdir()
    for name in ("policy.pt", "band.json", "ranges.pt"):
        (model / name).write_bytes(os.urandom(64))
    mission = d / "m.yaml"
    mission.write_text(MISSION.replace("tree: infer", f"tree: {tree}").replace("policy: default", f"policy: {model}"))
    (d / "target.json").write_text("{}")
    os.symlink(d / "target.json", d / "link.json")
    os.symlink("/dev/null", d / "devlink.json")
    (d / "folder").mkdir()
    return d


PACKAGE_FILES = sorted(str(p) for root in package_roots() for p in root.rglob("*") if p.is_file()
                       and "__pycache__" not in p.parts)  # the installed package's, wherever it is installed


@settings(FUZZ, max_examples=40)
@given(which=st.one_of(st.sampled_from(["m.yaml", "mytree.yaml", "model/policy.pt", "model/band.json",
                                        "model/ranges.pt", "link.json", "devlink.json", "folder", "/dev/full",
                                        "x" * 256 + ".json"]),
                       st.sampled_from(PACKAGE_FILES)),
       option=st.sampled_from(["--json", "--trace", "--rerun", "--preview"]))
def test_no_output_replaces_an_input_the_package_or_a_link(run_inputs, run_cli, which, option):
    target = Path(which) if which.startswith("/") else run_inputs / which
    before = target.read_bytes() if os.path.isfile(target) else None  # os.path: False for a name too long
    code, _, err = run_cli("run", run_inputs / "m.yaml", option, target, "--quiet")
    lines = [x for x in err.splitlines() if x.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith(str(target)) and option in lines[0], err
    if before is not None:
        assert target.read_bytes() == before
    assert os.path.islink(run_inputs / "link.json") and (run_inputs / "target.json").read_text() == "{}"
