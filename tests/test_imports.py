"""The import rules of docs/architecture.md, checked on the source (every import statement,
function-level ones included): no cycles between modules, and each package imports only the
layers below it. A new import that breaks a rule fails here with the offending edge."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("hexftc", "sitl")

# package prefix -> prefixes it may import (longest matching prefix wins); the same table as
# docs/architecture.md "Where code goes" (test_the_architecture_table_matches below)
ALLOWED = {
    "hexftc.model": ("hexftc.model",),
    "hexftc.scenario": ("hexftc.model", "hexftc.scenario"),
    "hexftc.control": ("hexftc.model", "hexftc.control"),
    "hexftc.link": ("hexftc.model", "hexftc.link"),
    "hexftc.outputs": ("hexftc.model", "hexftc.outputs"),
    "hexftc.args": ("hexftc.model",),
    "hexftc.companion": (
        "hexftc.model",
        "hexftc.scenario",
        "hexftc.control",
        "hexftc.link",
        "hexftc.outputs",
        "hexftc.args",
        "hexftc.companion",
    ),
    "sitl": ("hexftc.model", "hexftc.scenario", "hexftc.outputs", "sitl"),
    "sitl.autopilot": (
        "hexftc.model",
        "hexftc.scenario",
        "hexftc.link",
        "hexftc.outputs",
        "hexftc.args",
        "sitl",
    ),
    "sitl.ardupilot": (
        "hexftc.model",
        "hexftc.scenario",
        "hexftc.link",
        "hexftc.outputs",
        "hexftc.args",
        "sitl",
    ),
    "hexftc.analysis": (
        "hexftc.model",
        "hexftc.scenario",
        "hexftc.control",
        "hexftc.outputs",
        "hexftc.analysis",
    ),
    "hexftc.launch": ("hexftc", "sitl"),
    "hexftc.sim": ("hexftc", "sitl"),
    "hexftc.cli": ("hexftc", "sitl"),
    "hexftc.campaign": ("hexftc", "sitl"),
    "hexftc.ardupilot": ("hexftc", "sitl"),
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[module_name(path)] = path
    return out


def imports_of(path: Path, name: str, known: dict) -> set[str]:
    """Project modules imported anywhere in `path` (relative imports resolved)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            # `from pkg import mod` imports pkg.mod; `from mod import obj` imports mod
            names = [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            while n and n not in known:  # `from pkg import mod` or `from mod import obj`
                n = n.rpartition(".")[0]
            if n and n != name and n.split(".")[0] in PACKAGES:
                found.add(n)
    return found


def graph() -> dict[str, set[str]]:
    known = project_modules()
    return {m: imports_of(p, m, known) for m, p in known.items()}


def _rule(module: str):
    best = None
    for prefix in ALLOWED:
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best):
                best = prefix
    return best


def _allowed(target: str, prefixes) -> bool:
    return any(target == p or target.startswith(p + ".") for p in prefixes)


def test_every_module_has_a_rule():
    missing = [m for m in graph() if _rule(m) is None and m not in PACKAGES]
    assert not missing, f"modules without an import rule (add them to ALLOWED): {missing}"


def test_each_package_imports_only_the_layers_below_it():
    bad = []
    for mod, targets in graph().items():
        rule = _rule(mod)
        if rule is None:
            continue
        for t in sorted(targets):
            if not _allowed(t, ALLOWED[rule]) and t not in PACKAGES:
                bad.append(f"{mod} -> {t}")
    assert not bad, "forbidden imports:\n  " + "\n  ".join(bad)


_PLANT_NEVER = ("hexftc.control", "hexftc.companion", "hexftc.analysis", "hexftc.sim",
                "hexftc.cli", "hexftc.launch", "hexftc.campaign")  # fmt: skip
# package prefix -> prefixes it must not reach, even transitively
NEVER = {
    "hexftc.scenario": ("sitl",),
    "hexftc.control": ("sitl",),
    "hexftc.link": ("sitl", "hexftc.control"),
    "hexftc.outputs": ("sitl", "hexftc.control"),
    # what ships on a companion computer: no plant, no figures (matplotlib), no launcher
    "hexftc.companion": (
        "sitl",
        "hexftc.analysis",
        "hexftc.sim",
        "hexftc.launch",
        "hexftc.campaign",
    ),  # fmt: skip
    "sitl": _PLANT_NEVER,
    "sitl.autopilot": _PLANT_NEVER,
    "sitl.ardupilot": _PLANT_NEVER,
    "hexftc.analysis": ("sitl",),
}


def _reach(g: dict, start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for t in g.get(todo.pop(), ()):
            if t not in seen:
                seen.add(t)
                todo.append(t)
    return seen


def test_no_package_reaches_what_it_must_not():
    g = graph()
    bad = []
    for start in g:
        rule = _rule(start)
        if rule in NEVER:
            hits = sorted(t for t in _reach(g, start) if _allowed(t, NEVER[rule]))
            bad += [f"{start} reaches {t}" for t in hits]
    assert not bad, "forbidden (transitively):\n  " + "\n  ".join(bad)


def _architecture_table() -> dict[str, tuple[set, set]]:
    """docs/architecture.md "Where code goes": package -> (may import, never reaches)."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    section = text.split("## Where code goes", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("`"):
            names = [set(re.findall(r"`([a-z_.]+)`", c)) for c in cells]
            (pkg,) = names[0]
            rows[pkg] = (names[2], names[3])
    return rows


def test_the_architecture_table_matches_the_rules():
    table = _architecture_table()
    assert set(table) == set(ALLOWED), set(table) ^ set(ALLOWED)
    for pkg, (may, never) in table.items():
        assert may == set(ALLOWED[pkg]), (pkg, may ^ set(ALLOWED[pkg]))
        assert never == set(NEVER.get(pkg, ())), (pkg, never ^ set(NEVER.get(pkg, ())))


def test_no_import_cycles():
    g = graph()
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in g:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_checker_sees_a_forbidden_edge(tmp_path):
    """The checker itself can fail: a plant module importing the controller is caught."""
    known = {"sitl.x": tmp_path / "x.py", "hexftc.control.controller": None}
    (tmp_path / "x.py").write_text("def f():\n    from hexftc.control.controller import C\n")
    targets = imports_of(tmp_path / "x.py", "sitl.x", known)
    assert targets == {"hexftc.control.controller"}
    assert not _allowed("hexftc.control.controller", ALLOWED[_rule("sitl.x")])
