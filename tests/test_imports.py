"""The package's imports go downstream only, with no circles: read from the source (every import, also those inside
functions), not from what happens to be loaded."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "infer_bt"

# Each room's floor, lowest first: a module may import its own room and rooms on lower floors only. The order is the
# data flow (robot -> policy -> detector -> tree -> mission), with the shared file handling below it all.
FLOORS = {
    "infer_bt": 0, "yaml_core_schema": 0, "threads": 0, "compile_cache": 0, "signals": 0,
    "specfile": 1, "shipped": 1, "workers": 1,
    "output_files": 2, "tree_parameters": 2,
    "robot": 3, "ros_formats": 3,
    "sim": 4,
    "data": 5, "ros2": 5,
    "policy": 6,
    "ood": 7,
    "training": 8, "recovery": 8,
    "bt": 9,
    "mission": 10,
    "evaluation": 11, "viz": 11, "testing": 11,
    "bench": 12, "build_default": 12, "pytest_plugin": 12, "run_outputs": 12,
    "cli": 13,
    "entry": 14,
}


def module_name(path: Path) -> str:
    parts = ("infer_bt", *path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """Every infer_bt module ``path`` imports (``from .x import y`` counts ``x.y`` too when that is a module)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "infer_bt":
                continue
            for alias in node.names:  # `from .x import y`: the module x.y when y is one, else x itself
                sub = f"{target}.{alias.name}"
                rel = Path(*sub.split(".")[1:])
                is_module = (PACKAGE / rel).with_suffix(".py").exists() or (PACKAGE / rel).is_dir()
                out.add(sub if is_module else target)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "infer_bt"}
    out.discard(name)
    return out


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "infer_bt"


def graph() -> dict[str, set[str]]:
    return {module_name(p): imports(p) for p in PACKAGE.rglob("*.py")}


def test_every_room_has_a_floor():
    assert {room(m) for m in graph()} <= set(FLOORS), sorted({room(m) for m in graph()} - set(FLOORS))


def test_imports_go_downstream_only():
    upward = [f"{m} -> {t}" for m, targets in graph().items() for t in targets
              if room(t) != room(m) and FLOORS[room(t)] >= FLOORS[room(m)]]
    assert not upward, upward


def test_no_import_circles():
    g = graph()
    seen: dict[str, int] = {}  # 1: on the current path, 2: done
    circles = []

    def visit(m: str, path: list[str]) -> None:
        seen[m] = 1
        for t in sorted(g.get(m, ())):
            if t not in g:
                continue
            if seen.get(t) == 1:
                circles.append(path[path.index(t):] + [t] if t in path else [m, t])
            elif t not in seen:
                visit(t, path + [t])
        seen[m] = 2

    for m in sorted(g):
        if m not in seen:
            visit(m, [m])
    assert not circles, circles


def test_the_checker_sees_an_upward_import_and_a_circle(tmp_path):
    """The checks above could fail: a planted upward import and a planted circle are both found."""
    pkg = tmp_path / "infer_bt"
    (pkg / "sim").mkdir(parents=True)
    (pkg / "bt").mkdir()
    for f in ("__init__.py", "sim/__init__.py", "bt/__init__.py"):
        (pkg / f).write_text("")
    (pkg / "sim" / "world.py").write_text("from ..bt import tree\n")
    (pkg / "bt" / "tree.py").write_text("from ..sim import world\n")
    globals()["PACKAGE"], saved = pkg, PACKAGE
    try:
        g = graph()
        assert "infer_bt.bt.tree" in g["infer_bt.sim.world"]
        assert FLOORS[room("infer_bt.bt.tree")] > FLOORS[room("infer_bt.sim.world")]
        try:
            test_no_import_circles()
        except AssertionError as e:
            assert "infer_bt.bt.tree" in str(e)
        else:
            raise AssertionError("the planted circle was not found")
    finally:
        globals()["PACKAGE"] = saved
