"""Authoring: ``validate`` missions and trees, a mission's tree ``params``, the node palette, the detectors, the
mission schema."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from ..specfile import SpecError
from .app import app, out, say, show
from .inputs import (
    mission_arg,
)


def is_tree_file(p: Path) -> bool:
    """A tree file (XML, or YAML with a root) rather than a mission; read errors surface as `SpecError`."""
    from ..specfile import read_yaml

    if p.suffix == ".xml":
        return True
    data = read_yaml(p)[0]
    return isinstance(data, dict) and ("root" in data or not {"world", "legs"} & data.keys())


def check_builds(src) -> None:
    """Build a checked tree with no robot or policy attached: whatever `run` would refuse to build, validate refuses."""
    import py_trees

    from ..bt.loader import build_tree
    from ..bt.services import Services

    py_trees.blackboard.Blackboard.clear()
    try:
        build_tree(src, Services(None, None))  # type: ignore[arg-type]
    finally:
        py_trees.blackboard.Blackboard.clear()


@app.command()
def validate(paths: list[str] = typer.Argument(..., help="mission or tree files (YAML; trees also BT.CPP XML), or the "
                                              "names of built-in missions and trees")) -> None:
    """Check mission and tree files; one line per bad file (file:line: field: message), exit 2 if any is bad.

    A mission is checked with the tree it names (its detection/recovery values override the tree's parameters, and
    each must be one the tree declares), and against the policy it names (the model files are there and whole; its
    band.json is finite and fits the mission's alpha, chunk and debounce). Trees are built, and a node that must run
    every tick under a composite with memory gets a warning.
    """
    from ..bt.loader import check_tree
    from ..bt.tree_source import read_tree
    from ..mission.runner import check_policy, check_route, mission_tree
    from ..mission.schema import load_mission
    from ..shipped import MISSION_SUFFIXES, TREE_SUFFIXES, resolve

    bad = broken = 0
    for name in paths:
        p = resolve(name, "mission", MISSION_SUFFIXES) or resolve(name, "tree", TREE_SUFFIXES) or Path(name)
        try:
            if is_tree_file(p):
                src = check_tree(read_tree(p))
                check_builds(src)
                what = f"tree {src.name}, {sum(1 for _ in src.bt_index[src.main_id].iter()) - 1} nodes"
            else:
                m = load_mission(p)
                src, _ = mission_tree(m)
                check_builds(src)
                check_policy(m, src)
                check_route(m)
                what = f"tree {src.name}, policy {m.policy}"
            for line in src.warnings:
                say(line, "yellow")
            show(f"{p}: ok ({what})")
        except SpecError as e:
            say(str(e))
            bad += 1
        except Exception as e:  # noqa: BLE001 - one file's internal error must not change the others' verdicts
            first = (str(e).splitlines() or [""])[0]
            say(f"{p}: {type(e).__name__}: {first}", "red", "internal error: ")
            broken += 1
    if broken:
        raise typer.Exit(1)
    if bad:
        raise typer.Exit(2)


@app.command()
def params(
    mission_path: str = typer.Argument(..., metavar="MISSION", help="a mission path or a built-in mission"),
    tree: Optional[str] = typer.Option(None, help="another tree than the mission's (a name or a path)"),
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object: name -> {value, source, file, line}"),
) -> None:
    """The tree parameters a mission runs with, and where each value comes from: the tree's defaults, or the
    mission's detection / recovery sections."""
    from ..mission.runner import mission_tree

    mission = mission_arg(mission_path)
    src, dropped = mission_tree(mission, tree)
    rows = {k: {"value": v.value, "source": v.source, "file": v.path, "line": v.line, "field": v.field}
            for k, v in src.effective.items()}
    if json_flag:
        print(json.dumps({"mission": mission.name, "tree": src.name, "tree_file": str(src.path), "parameters": rows,
                          "not_declared": dropped}))
        return
    t = Table(title=f"{mission.name} · tree {src.name} ({src.path})")
    for c in ("parameter", "value", "from", "where"):
        t.add_column(c)
    for k, r in rows.items():
        t.add_row(k, str(r["value"]), r["source"], f"{r['file']}:{r['line']}", style="bold" if r["source"] == "mission" else None)
    out.print(t)
    if dropped:
        say(f"the mission sets {', '.join(dropped)}, which tree {src.name!r} does not declare", "yellow", "note: ")


@app.command()
def nodes(markdown: bool = typer.Option(False, "--markdown", help="print the Markdown reference (docs/nodes.md)"),
          groot: bool = typer.Option(False, "--groot", help="print a Groot2 palette (TreeNodesModel XML) of the "
                                     "project's nodes: load it in Groot2 to draw trees with them")) -> None:
    """List the node palette: every node type a tree may use, its parameters, ports and statuses."""
    from ..bt.palette import PALETTE, palette_markdown

    if markdown:
        print(palette_markdown(), end="")
        return
    if groot:
        from ..bt.groot_palette import groot_palette

        print(groot_palette(), end="")
        return
    t = Table(title="node palette (infer-bt nodes --markdown for the full reference)")
    for c in ("type", "kind", "parameters", "ports"):
        t.add_column(c)
    for n in PALETTE.values():
        t.add_row(n.tag, n.kind, ", ".join(k + (" (required)" if p.required else f"={p.default!r}") for k, p in n.params.items()),
                  ", ".join(f"{k}({p.direction})" for k, p in n.ports.items()))
    out.print(t)


@app.command("detectors")
def detectors_cmd(json_flag: bool = typer.Option(False, "--json", help="print one JSON object: name -> what it declares")
                  ) -> None:
    """List the registered detector kinds (this package's, and those added by an ``infer_bt.detectors`` entry point):
    what each is, how its band is fitted, and whether it serves goal-conditioned policies."""
    from ..ood.detectors import registry

    kinds = {k: {"help": c.help, "aliases": list(c.aliases), "sides": 2 if c.two_sided else 1,
                 "goal_policies": c.goal_policies, "change_channel": c.change_channel,
                 "fitted_by": "train-baseline, then calibrate" if c.trained else "calibrate", "module": c.__module__}
             for k, c in registry().items()}
    if json_flag:
        print(json.dumps(kinds, indent=2))
        return
    t = Table(title="detector kinds (`--detector NAME` in calibrate, run, eval, ood-report, benchmark-ood)")
    for c in ("name", "what it is", "band", "goal policies", "fitted by"):
        t.add_column(c)
    for k, d in kinds.items():
        t.add_row(k + (f" ({', '.join(d['aliases'])})" if d["aliases"] else ""), d["help"],
                  f"{d['sides']}-sided" + ("" if d["change_channel"] else ", no change channel"),
                  "yes" if d["goal_policies"] else "no", d["fitted_by"])
    out.print(t)


@app.command()
def schema() -> None:
    """Print the mission file JSON Schema (for editor autocompletion)."""
    from ..mission.schema import MissionSpec

    print(json.dumps(MissionSpec.model_json_schema(), indent=2))
