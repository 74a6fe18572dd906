"""The import rules of docs/architecture.md, checked on the source (every import statement,
function-level ones included): no cycles between modules, and each package imports only the
layers below it. A new import that breaks a rule fails here with the offending edge."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("hexftc", "sitl")

# package prefix -> prefixes it may import (longest matching prefix wins)
ALLOWED = {
    "hexftc.model": ("hexftc.model",),
    "hexftc.control": ("hexftc.model", "hexftc.control"),
    "sitl": (
        "hexftc.model",
        "sitl",
        "hexftc.args",
        "hexftc.link.wire",
        "hexftc.link.transport",
        "hexftc.link.security",
        "hexftc.link.gcpacer",
        "hexftc.link.runstats",
        "hexftc.outputs.trace",
        "hexftc.outputs.files",
        "hexftc.outputs.provenance",
    ),
    "hexftc.outputs": ("hexftc.model", "hexftc.control", "hexftc.outputs"),
    "hexftc.args": ("hexftc.model.config",),  # the limits shared with the schemas
    "hexftc.warmup": ("hexftc.model", "hexftc.control", "sitl"),
    "hexftc.link": (
        "hexftc.model",
        "hexftc.control",
        "hexftc.outputs",
        "hexftc.link",
        "hexftc.args",
        "hexftc.warmup",
        "sitl.scenario",
    ),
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


def test_the_plant_side_never_reaches_the_controller_or_the_loop():
    g = graph()
    forbidden = ("hexftc.control", "hexftc.sim", "hexftc.cli", "hexftc.campaign", "hexftc.warmup")
    for start in (m for m in g if m == "sitl" or m.startswith("sitl.")):
        seen, todo = set(), [start]
        while todo:
            m = todo.pop()
            for t in g.get(m, ()):
                if t not in seen:
                    seen.add(t)
                    todo.append(t)
        hits = sorted(t for t in seen if _allowed(t, forbidden))
        assert not hits, f"{start} reaches {hits} (transitively)"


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
