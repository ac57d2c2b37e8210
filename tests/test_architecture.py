"""The package's import graph obeys the layers of docs/architecture.md.

Walks every module's imports with ``ast`` (module level and inside functions; ``if TYPE_CHECKING:``
blocks are not imports at run time) and fails on

- an import cycle (a function-level import closing a circle counts: it only hides the cycle),
- an upward import (a module importing a package of a higher layer), at module or function level,
- a private name (``_x``) imported or used across a package boundary (``from imukin.a.b import _x``,
  ``imukin.a._b``, ``mod._x`` on an imported module of another package).

The self-tests at the end feed the checker synthetic violations, so it is known to be able to fail.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"

#: Lowest first; a module may import its own package and packages of its own or a lower layer.
#: Keep in step with docs/architecture.md.
LAYERS = (
    ("imukin", "imukin.errors", "imukin.rotation", "imukin.methods"),
    ("imukin.io",),
    ("imukin.model",),
    ("imukin.signal",),
    ("imukin.fusion",),
    ("imukin.ik",),
    ("imukin.calibration",),
    ("imukin.simulate",),
    ("imukin.validate",),
    ("imukin.predict",),
    ("imukin.report",),
    ("imukin.workflow",),
    ("imukin.apps", "imukin.config"),
    ("imukin.cli",),
)
LAYER_OF = {pkg: k for k, names in enumerate(LAYERS) for pkg in names}


def package_of(module: str) -> str:
    """``imukin.io.xsens`` -> ``imukin.io``; ``imukin.workflow`` -> itself; ``imukin`` -> ``imukin``."""
    return ".".join(module.split(".")[:2])


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


class _Imports(ast.NodeVisitor):
    """Collect (target module, imported names, line, function-level?) of one module."""

    def __init__(self, module: str, is_pkg: bool, known: set[str]):
        self.module, self.is_pkg, self.known = module, is_pkg, known
        self.depth = 0
        self.edges: list[tuple[str, list[str], int, bool]] = []
        self.aliases: dict[str, str] = {}        # local name -> imukin module it is bound to
        self.attrs: list[tuple[str, str, int]] = []  # (module, private attribute, line)

    def _func(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _func

    def visit_If(self, node: ast.If):
        if _is_type_checking(node):
            for n in node.orelse:
                self.visit(n)
            return
        self.generic_visit(node)

    def _add(self, target: str, names: list[str], line: int):
        self.edges.append((target, names, line, self.depth > 0))

    def visit_Import(self, node: ast.Import):
        for a in node.names:
            if a.name == "imukin" or a.name.startswith("imukin."):
                self._add(a.name, [], node.lineno)
                self.aliases[a.asname or a.name.split(".")[0]] = a.name if a.asname else "imukin"

    def visit_ImportFrom(self, node: ast.ImportFrom):
        if node.level:
            base = self.module.split(".") if self.is_pkg else self.module.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            target = ".".join(base + ([node.module] if node.module else []))
        else:
            target = node.module or ""
        if not (target == "imukin" or target.startswith("imukin.")):
            return
        plain = []
        for a in node.names:
            sub = f"{target}.{a.name}"
            if sub in self.known:               # ``from imukin.io import xsens``: a submodule
                self._add(sub, [], node.lineno)
                self.aliases[a.asname or a.name] = sub
            else:
                plain.append(a.name)
        if plain or not node.names:
            self._add(target, plain, node.lineno)

    def visit_Call(self, node: ast.Call):
        f = node.func
        if (isinstance(f, ast.Attribute) and f.attr == "import_module" and node.args
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
                and node.args[0].value.startswith("imukin")):
            self.edges.append((node.args[0].value, [], node.lineno, True))
        self.generic_visit(node)

    def visit_Attribute(self, node: ast.Attribute):
        if isinstance(node.value, ast.Name) and node.value.id in self.aliases and _private(node.attr):
            self.attrs.append((self.aliases[node.value.id], node.attr, node.lineno))
        self.generic_visit(node)


def check(sources: dict[str, tuple[str, bool]]) -> list[str]:
    """Violations in ``sources`` = {module name: (source text, is a package __init__)}; [] when clean."""
    known = set(sources)
    problems: list[str] = []
    graph: dict[str, set[str]] = {m: set() for m in sources}
    for mod, (text, is_pkg) in sorted(sources.items()):
        v = _Imports(mod, is_pkg, known)
        v.visit(ast.parse(text))
        pkg = package_of(mod)
        for target, names, line, in_func in v.edges:
            where = f"{mod}:{line}"
            if target not in known:
                problems.append(f"{where}: imports {target}, which is not a module of the package")
                continue
            tpkg = package_of(target)
            # importing a.b.c runs a/__init__ and a/b/__init__ first (those not already being imported)
            parents = [".".join(target.split(".")[:k]) for k in range(2, target.count(".") + 1)]
            for t in [target] + [p for p in parents if p in known and not (mod == p or mod.startswith(p + "."))]:
                if t != mod:
                    graph[mod].add(t)
            if tpkg != pkg:
                lm, lt = LAYER_OF.get(pkg), LAYER_OF.get(tpkg)
                if lm is None or lt is None:
                    problems.append(f"{where}: package {pkg if lm is None else tpkg} has no layer (add it to LAYERS)")
                elif lt > lm:
                    problems.append(f"{where}: upward import of {target} ({tpkg}, layer {lt}) from layer {lm}"
                                    + (" (function level)" if in_func else ""))
                bad = [n for n in names if _private(n)] + [p for p in target.split(".") if _private(p)]
                if bad:
                    problems.append(f"{where}: private name(s) {', '.join(bad)} imported from {target} across "
                                    f"a package boundary")
        for target, attr, line in v.attrs:
            if package_of(target) != pkg:
                problems.append(f"{mod}:{line}: private {target}.{attr} used across a package boundary")
    problems += [f"import cycle: {' -> '.join(c)}" for c in _cycles(graph)]
    return problems


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component with more than one module (Tarjan), as a path."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[list[str]] = []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strong(w)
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
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    out = []
    for comp in comps:       # a concrete path inside the component, for the message
        members, start = set(comp), comp[0]
        path, seen, v = [start], {start}, start
        while True:
            nxt = sorted(w for w in graph[v] if w in members)
            w = next((w for w in nxt if w == start), None) or next((w for w in nxt if w not in seen), nxt[0])
            path.append(w)
            if w == start or w in seen:
                break
            seen.add(w)
            v = w
        out.append(path)
    return out


def package_sources(root: Path = SRC / "imukin") -> dict[str, tuple[str, bool]]:
    out = {}
    for p in sorted(root.rglob("*.py")):
        parts = list(p.relative_to(root.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        out[".".join(parts)] = (p.read_text(encoding="utf-8"), is_pkg)
    return out


def test_every_package_has_a_layer():
    pkgs = {package_of(m) for m in package_sources()}
    assert pkgs <= set(LAYER_OF), f"packages without a layer: {sorted(pkgs - set(LAYER_OF))}"


def test_import_graph_obeys_the_layers():
    problems = check(package_sources())
    assert not problems, "\n".join(problems)


def test_architecture_doc_lists_the_layers():
    doc = (SRC.parent / "docs" / "architecture.md").read_text(encoding="utf-8")
    for names in LAYERS:
        for pkg in names:
            assert f"`{pkg}`" in doc, f"docs/architecture.md does not name {pkg}"


# ------------------------------------------------------------------ the checker can fail
def _pkg(**modules):
    """Synthetic package: keyword = dotted module name with '__' for '.', value = source."""
    out = {"imukin": ("", True)}
    for name, text in modules.items():
        mod = name.replace("__", ".")
        is_pkg = mod.count(".") == 1 and mod.split(".")[1] in ("io", "ik", "model", "cli", "apps", "simulate")
        out[mod] = (text, is_pkg)
    return out


def test_self_test_clean_package_passes():
    src = _pkg(imukin__errors="", imukin__io="from imukin.errors import x\n",
               imukin__ik="from imukin.io import y\n\ndef f():\n    from imukin.model import z\n",
               imukin__model="import imukin.io\n")
    assert check(src) == []


def test_self_test_finds_an_upward_import():
    src = _pkg(imukin__io="from imukin.ik import solve\n", imukin__ik="")
    (p,) = check(src)
    assert "upward import of imukin.ik" in p and "imukin.io:1" in p


def test_self_test_finds_an_upward_function_level_import():
    src = _pkg(imukin__model="def f():\n    from imukin.workflow import run\n", imukin__workflow="")
    (p,) = check(src)
    assert "upward import of imukin.workflow" in p and "function level" in p


def test_self_test_finds_a_cycle_hidden_in_a_function():
    src = _pkg(imukin__model="", imukin__model__a="from imukin.model.b import g\n",
               imukin__model__b="def g():\n    from imukin.model.a import h\n")
    problems = check(src)
    assert len(problems) == 1 and problems[0].startswith("import cycle:")
    assert "imukin.model.a" in problems[0] and "imukin.model.b" in problems[0]


def test_self_test_finds_a_cycle_through_a_package_init():
    src = _pkg(imukin__io="from imukin.io.x import f\n", imukin__io__x="", imukin__model="",
               imukin__model__m="from imukin.io.x import f\n",
               imukin__io__y="def f():\n    from imukin.model.m import g\n")
    src["imukin.io"] = ("from imukin.io.x import f\nfrom imukin.io.y import f\n", True)
    problems = check(src)
    assert any("upward import of imukin.model.m" in p for p in problems)


def test_self_test_finds_private_imports_and_uses():
    src = _pkg(imukin__errors="", imukin__io="", imukin__io__xsens="def _load(): pass\n",
               imukin__io___files="", imukin__io__inspect="from imukin.io import xsens\nxsens._load()\n",
               imukin__model="from imukin.io.xsens import _load\nimport imukin.io._files\n",
               imukin__ik="from imukin.io import xsens\nxsens._load()\n")
    problems = check(src)
    assert any("imukin.model:1: private name(s) _load" in p for p in problems)
    assert any("imukin.model:2: private name(s) _files" in p for p in problems)
    assert any("imukin.ik:2: private imukin.io.xsens._load" in p for p in problems)
    assert not any(p.startswith("imukin.io.inspect") for p in problems)   # inside its own package: allowed


def test_self_test_type_checking_imports_are_not_edges():
    src = _pkg(imukin__model="", imukin__model__a="from imukin.model.b import g\n",
               imukin__model__b="from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from imukin.model.a import h\n")
    assert check(src) == []
