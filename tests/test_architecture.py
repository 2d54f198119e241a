"""Architecture properties of the package: no import cycles, imports only downward through the layers,
no private names imported across modules (read from the source with ``ast``, nothing is imported)."""
import ast
from collections import defaultdict
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "tilegen_mi"

#: top-level module or subpackage -> layer; a module may import only from its own layer or below.
LAYERS = {
    "errors": 0, "system": 0, "classes": 0, "periodic": 0, "atomic": 0, "checks": 0, "jsonio": 0,
    "output": 0, "paths": 0, "progress": 0, "shapes": 0,
    "maps": 1, "tiling": 1,
    "render": 2, "nets": 2,
    "features": 3, "sheets": 3,
    "data": 4,
    "export": 5, "view": 5,
    "capture": 6, "training": 6,
    "generate": 7, "edit": 7, "batch": 7, "rectify": 7, "demo": 7, "doctor": 7, "cli": 7, "__main__": 7,
}


def _modules() -> dict:
    mods = {}
    for f in PKG.rglob("*.py"):
        parts = f.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = f
    return mods


def _graph():
    mods = _modules()
    edges, private = defaultdict(set), []
    for name, f in mods.items():
        pkg = name if f.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if not target.startswith("tilegen_mi"):
                    continue
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    dst = sub if sub in mods else target
                    if dst in mods and dst != name:
                        edges[name].add(dst)
                    if dst == target and a.name.startswith("_") and not a.name.startswith("__"):
                        private.append(f"{name} imports {target}.{a.name}")
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in mods and a.name != name:
                        edges[name].add(a.name)
    return mods, edges, private


def _top(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_module_has_a_layer():
    mods, _, _ = _graph()
    missing = sorted({_top(m) for m in mods if _top(m)} - set(LAYERS))
    assert not missing, f"add these to LAYERS: {missing}"


def test_imports_only_go_down_the_layers():
    mods, edges, _ = _graph()
    # the package root only holds __version__ and lazy attribute re-exports (resolved on first use)
    bad = [f"{a} -> {b}" for a, bs in edges.items() if _top(a) for b in bs
           if _top(b) and LAYERS.get(_top(b), 99) > LAYERS.get(_top(a), -1)]
    assert not bad, bad


def _cycles(nodes, edges) -> list:
    state, cycles = {}, []

    def visit(v, stack):
        state[v] = 1
        stack.append(v)
        for w in sorted(edges.get(v, ())):
            if state.get(w) == 1:
                cycles.append(stack[stack.index(w):] + [w])
            elif w not in state:
                visit(w, stack)
        stack.pop()
        state[v] = 2

    for v in sorted(nodes):
        if v not in state:
            visit(v, [])
    return cycles


def test_no_import_cycles():
    mods, edges, _ = _graph()
    cycles = _cycles(set(mods), edges)
    # a package __init__ re-exporting its own submodules is not a cycle of concepts
    cycles = [c for c in cycles if not all(x == c[0] or x.startswith(c[0] + ".") for x in c)]
    assert not cycles, cycles


def test_no_package_cycles():
    """Packages (and top-level modules) form an acyclic graph: a module of package A importing from package B
    and one of B importing from A is a cycle even when no two modules import each other."""
    mods, edges, _ = _graph()
    pkg_edges = {}
    for a, bs in edges.items():
        for b in bs:
            if _top(a) and _top(b) and _top(a) != _top(b):
                pkg_edges.setdefault(_top(a), set()).add(_top(b))
    cycles = _cycles({_top(m) for m in mods if _top(m)}, pkg_edges)
    assert not cycles, cycles


def test_package_cycle_check_catches_a_cycle():
    assert _cycles({"capture", "validate"}, {"capture": {"validate"}, "validate": {"capture"}})
    assert not _cycles({"capture", "maps"}, {"capture": {"maps"}})


def test_library_modules_are_at_most_450_lines():
    long = {str(f.relative_to(PKG)): n for f in PKG.rglob("*.py")
            if (n := len(f.read_text().splitlines())) > 450}
    assert not long, long


def test_no_private_names_across_modules():
    _, _, private = _graph()
    assert not private, private
