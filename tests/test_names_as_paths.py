"""A name far too long to be a path, wherever a name may be a path, is bad input at its field (exit 2, one line),
never an OSError (``File name too long``) escaping as an internal error."""

import pytest

LONG = "x" * 5000
MISSION = """name: t
seed: 0
world:
  segments:
    - {{kind: corridor, length_m: 20}}
legs:
  - {{name: a, end_m: 15, time_budget_s: 60}}
{field}: {value}
"""


@pytest.mark.parametrize("field", ["tree", "policy", "detector"])
@pytest.mark.parametrize("command", ["validate", "run"])
def test_a_mission_field_too_long_to_be_a_path(tmp_path, run_cli, field, command):
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.format(field=field, value=LONG))
    code, _, err = run_cli(command, p)
    assert code == 2, err
    line = err.strip()
    assert len(line.splitlines()) == 1 and line.startswith(f"{p}:8: {field}")


@pytest.mark.parametrize("args", [
    ("run", LONG), ("validate", LONG), ("eval", LONG), ("params", "nf2_dead_end", "--tree", LONG),
    ("run", "nf2_dead_end", "--tree", LONG), ("plot", LONG, "--out", "{tmp}/p.png"),
    ("ood-report", "--model", LONG, "--out", "{tmp}/r"), ("closed-loop", "--model", LONG),
    ("calibrate", "--model", LONG, "--data", LONG), ("guard-report", "--model", LONG),
    ("run", "nf2_dead_end", "--json", "{tmp}/" + "y" * 300 + ".json"),
])
def test_an_option_too_long_to_be_a_path(tmp_path, run_cli, args):
    code, _, err = run_cli(*(a.replace("{tmp}", str(tmp_path)) for a in args))
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "internal error" not in err and "Traceback" not in err
