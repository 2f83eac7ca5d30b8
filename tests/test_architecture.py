"""The package's import graph is a DAG with the layers a newcomer can draw:

    params/maths (errors, fiber, frame, optics, microfacets, grid, special, backend, version, jit_inputs,
    cache, ellipse) <- lobes <- models (+ sampling) <- tables <- {suite, analysis, render}
    simulator <- params/maths only; models never import it: a model reads its table, and tables/
    (which may simulate) builds it;  suite -> analysis, never the reverse;
    Mitsuba only in render/, tools/ and fiberlab/mitsuba.py;  the CLI and fiberlab.mitsuba (entry
    points) imported by nobody.

Models are composed, not inherited (:func:`model_inheritance`): a class that sets ``name`` is a
concrete model and inherits no other concrete model; no code in models/ or sampling/ tests which
class an object is or which method it has (:func:`class_tests`).

The graph is built from the source (an AST walk of src/fiberlab: every ``import``, ``from ...
import`` and ``importlib.import_module("fiberlab....")`` of a literal name, relative ones resolved,
those inside functions included), so nothing is imported to check it. Each checker is also run on a small fake graph (the negative controls), so that a checker that
silently finds nothing cannot pass.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
ROOT = "fiberlab"

#: the leaf layer: parameters and maths, importing nothing of fiberlab but each other
MATHS = {"errors", "fiber", "frame", "optics", "microfacets", "grid", "special", "backend", "version", "jit_inputs",
         "cache", "ellipse"}
#: what each part may import from fiberlab (besides itself); parts not listed are unrestricted
#: except for the rules of :func:`forbidden_edges`
ALLOWED = {
    **{m: MATHS for m in MATHS},
    "outputs": MATHS,
    "integrity": MATHS,
    "io": MATHS | {"outputs", "integrity"},
    "progress": MATHS,
    "simulator": MATHS,
    "lobes": MATHS,
    "sampling": MATHS | {"lobes"},
    "models": MATHS | {"lobes", "sampling", "io"},
    "tables": MATHS | {"lobes", "models", "simulator"},
}
#: places that may import Mitsuba
MITSUBA_PLACES = {"render", "tools", "mitsuba"}


@dataclass(frozen=True)
class Import:
    """One imported thing: the module it comes from (a fiberlab module, or the first segment of an
    external one), the name taken from it (None for ``import x``) and where."""

    target: str
    name: str | None
    line: int


def modules(src: Path = SRC, root: str = ROOT) -> dict[str, Path]:
    """{module name: file} of every module of the package (``__init__`` is the package itself)."""
    out = {}
    for f in sorted((src / root).rglob("*.py")):
        parts = list(f.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = f
    return out


def _resolve(module: str, is_package: bool, level: int, name: str | None) -> str:
    """The absolute module of ``from <level dots><name> import ...`` written in ``module``."""
    if level == 0:
        return name or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _known(target: str, known: set[str]) -> str | None:
    """The longest prefix of ``target`` that is a fiberlab module."""
    parts = target.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in known:
            return ".".join(parts[:k])
    return None


def build_graph(src: Path = SRC, root: str = ROOT) -> dict[str, list[Import]]:
    """{module: [Import, ...]} of every module under ``src/root``."""
    files = modules(src, root)
    known = set(files)
    graph = {}
    for mod, path in files.items():
        is_package = path.name == "__init__.py"
        out = []
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                for a in node.names:
                    out.append(Import(_known(a.name, known) or a.name.split(".")[0], None, node.lineno))
            elif isinstance(node, ast.Call) and _is_import_module(node):
                name = node.args[0].value
                out.append(Import(_known(name, known) or name.split(".")[0], None, node.lineno))
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(mod, is_package, node.level, node.module)
                if base == "__future__":
                    continue
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    if sub in known:                        # from package import submodule
                        out.append(Import(sub, None, node.lineno))
                    else:
                        out.append(Import(_known(base, known) or base.split(".")[0], a.name, node.lineno))
        graph[mod] = out
    return graph


def _is_import_module(node: ast.Call) -> bool:
    """``importlib.import_module("literal")`` or ``import_module("literal")``."""
    f = node.func
    named = (isinstance(f, ast.Attribute) and f.attr == "import_module") or (isinstance(f, ast.Name) and f.id == "import_module")
    return named and len(node.args) >= 1 and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)


def part(module: str, root: str = ROOT) -> str:
    """The top-level part of the package a module belongs to ('' for the package root)."""
    parts = module.split(".")
    return parts[1] if parts[0] == root and len(parts) > 1 else ("" if module == root else parts[0])


def package_of(module: str, graph) -> str:
    """The package a module lives in (a package's ``__init__`` lives in the package itself)."""
    is_package = any(m.startswith(module + ".") for m in graph)
    return module if is_package else module.rpartition(".")[0]


def internal_edges(graph, root: str = ROOT) -> dict[str, set[str]]:
    return {m: {i.target for i in imps if i.target == root or i.target.startswith(root + ".")}
            for m, imps in graph.items()}


def find_cycles(graph, root: str = ROOT) -> list[list[str]]:
    """Strongly connected components with more than one module (or a module importing itself)."""
    edges = internal_edges(graph, root)
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):                      # Tarjan's algorithm
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def private_imports(graph, root: str = ROOT) -> list[str]:
    """Private names (``_x``, not dunders) a module takes from a module of another package."""
    out = []
    for mod, imps in graph.items():
        for i in imps:
            if not (i.target == root or i.target.startswith(root + ".")):
                continue
            private_name = i.name is not None and i.name.startswith("_") and not i.name.endswith("__")
            private_module = any(s.startswith("_") for s in i.target.split("."))
            if (private_name or private_module) and package_of(i.target, graph) != package_of(mod, graph):
                out.append(f"{mod}:{i.line} imports {i.name or i.target} from {i.target}")
    return out


def forbidden_edges(graph, root: str = ROOT) -> list[str]:
    """Imports that break the layering of the module docstring."""
    out = []
    for mod, imps in graph.items():
        src = part(mod, root)
        for i in imps:
            internal = i.target == root or i.target.startswith(root + ".")
            dst = part(i.target, root) if internal else None
            why = None
            if not internal:
                if i.target == "mitsuba" and src not in MITSUBA_PLACES:
                    why = "imports Mitsuba outside render/, tools/ and fiberlab/mitsuba.py"
            elif dst == src:
                continue
            elif dst == "cli":
                why = "imports the command line (only the command line may)"
            elif i.target == f"{root}.mitsuba":
                why = "imports fiberlab.mitsuba (the users' entry point; the package uses render.plugins)"
            elif dst == "tools" and src not in ("cli", "tools"):
                why = "imports the tools (only the command line may)"
            elif dst == "suite" and src in ("models", "lobes", "sampling", "simulator", "analysis"):
                why = "imports the suite (the suite reads the library, not the reverse)"
            elif src in ALLOWED and dst not in ALLOWED[src]:
                why = f"{src or 'the package root'} may import only {', '.join(sorted(ALLOWED[src]))}"
            if why:
                out.append(f"{mod}:{i.line} -> {i.target}: {why}")
    return out


@dataclass(frozen=True)
class ClassDef:
    module: str
    name: str
    bases: tuple[str, ...]
    concrete: bool          # sets ``name = "<string>"`` in its body
    line: int


def _base_name(node) -> str:
    return node.attr if isinstance(node, ast.Attribute) else getattr(node, "id", "?")


def class_defs(src: Path = SRC, root: str = ROOT) -> list[ClassDef]:
    out = []
    for mod, path in modules(src, root).items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ClassDef):
                concrete = any(isinstance(b, ast.Assign) and any(getattr(t, "id", None) == "name" for t in b.targets)
                               and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)
                               for b in node.body)
                out.append(ClassDef(mod, node.name, tuple(_base_name(b) for b in node.bases), concrete, node.lineno))
    return out


def model_inheritance(classes: list[ClassDef]) -> list[str]:
    """Concrete models (classes setting ``name``) that inherit another concrete model, at any depth."""
    by_name = {c.name: c for c in classes}
    out = []
    for c in classes:
        if not c.concrete:
            continue
        seen, todo = set(), list(c.bases)
        while todo:
            b = todo.pop()
            if b in seen or b not in by_name:
                continue
            seen.add(b)
            if by_name[b].concrete:
                out.append(f"{c.module}:{c.line} {c.name} inherits the concrete model {b}")
            todo.extend(by_name[b].bases)
    return out


def _type_test(node) -> bool:
    """type(x), x.__class__ or isinstance(self, ...) (an expression that tests which class)."""
    if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "type":
        return True
    if isinstance(node, ast.Attribute) and node.attr == "__class__":
        return True
    return (isinstance(node, ast.Call) and getattr(node.func, "id", None) in ("isinstance", "issubclass")
            and node.args and getattr(node.args[0], "id", None) == "self")


def class_tests(src: Path = SRC, root: str = ROOT, places=("models", "sampling")) -> list[str]:
    """Code in ``places`` that tests which class an object is (type(...) or __class__ compared,
    isinstance(self, ...)) or which method it has (``A.f is B.g``: method identity)."""
    out = []
    for mod, path in modules(src, root).items():
        if part(mod, root) not in places:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Compare):
                operands = [node.left, *node.comparators]
                if any(_type_test(o) or (isinstance(o, ast.Attribute) and _type_test(o.value)) for o in operands):
                    out.append(f"{mod}:{node.lineno} compares a class")
                elif any(isinstance(op, (ast.Is, ast.IsNot)) for op in node.ops) and \
                        all(isinstance(o, ast.Attribute) for o in operands):
                    out.append(f"{mod}:{node.lineno} compares methods by identity")
            elif isinstance(node, ast.Call) and _type_test(node) and getattr(node.func, "id", None) != "type":
                out.append(f"{mod}:{node.lineno} tests isinstance(self, ...)")
    return out


# --- the package ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def graph():
    return build_graph()


def test_the_graph_sees_the_package(graph):
    # the walk finds the layers and their edges (a broken walk would make every check below pass)
    assert {"fiberlab.simulator", "fiberlab.lobes.azimuthal", "fiberlab.models.deon2011",
            "fiberlab.sampling.fixed_point", "fiberlab.cli", "fiberlab.version"} <= set(graph)
    edges = internal_edges(graph)
    assert "fiberlab.lobes.azimuthal" in edges["fiberlab.models.lobe_sum"]
    assert "fiberlab.sampling.fixed_point" in edges["fiberlab.models.lobe_sum"]
    assert "fiberlab.simulator.tracer" in edges["fiberlab.simulator"]        # relative, module level
    assert "fiberlab.simulator" in edges["fiberlab.cli"]                      # inside a function
    assert "mitsuba" in {i.target for i in graph["fiberlab.render.plugins"]}


def test_no_import_cycle(graph):
    assert find_cycles(graph) == []


def test_no_private_name_across_packages(graph):
    assert private_imports(graph) == []


def test_no_forbidden_edge(graph):
    assert forbidden_edges(graph) == []


def test_no_concrete_model_inherits_another():
    classes = class_defs()
    concrete = {c.name for c in classes if c.concrete}
    assert {"DEon2011", "NonSeparable", "FiberLab2026", "Chiang2016", "Huang2022"} <= concrete   # the walk sees them
    assert model_inheritance(classes) == []


def test_no_code_tests_which_class_or_method_it_has():
    assert class_tests() == []


# --- negative controls --------------------------------------------------------------------------------

def test_checkers_report_inherited_models_and_class_tests(tmp_path):
    pkg = tmp_path / "fiberlab"
    (pkg / "models").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "models" / "__init__.py").write_text("")
    (pkg / "models" / "a.py").write_text(
        "class Base:\n    pass\n\nclass A(Base):\n    name = 'a'\n\nclass Mid(A):\n    pass\n\n"
        "class B(Mid):\n    name = 'b'\n\n    def f(self):\n        if type(self).g is A.g:\n            return 1\n"
        "        if self.__class__ == A:\n            return 2\n        if B.g is not A.g:\n            return 3\n"
        "        return isinstance(self, A)\n\nclass C(Base):\n    name = 'c'\n")
    (pkg / "models" / "b.py").write_text(
        "import importlib\n\ndef f():\n    return importlib.import_module('fiberlab.mitsuba')\n")
    (pkg / "mitsuba.py").write_text("")
    assert model_inheritance(class_defs(tmp_path)) == ["fiberlab.models.a:10 B inherits the concrete model A"]
    assert class_tests(tmp_path) == ["fiberlab.models.a:14 compares a class", "fiberlab.models.a:16 compares a class",
                                     "fiberlab.models.a:18 compares methods by identity",
                                     "fiberlab.models.a:20 tests isinstance(self, ...)"]
    g = build_graph(tmp_path)
    assert ("fiberlab.mitsuba", None) in {(i.target, i.name) for i in g["fiberlab.models.b"]}   # the importlib edge
    assert any("fiberlab.models.b:4 -> fiberlab.mitsuba" in b for b in forbidden_edges(g))


def _fake(edges: dict[str, list[tuple[str, str | None]]]) -> dict[str, list[Import]]:
    return {m: [Import(t, n, 1) for t, n in imps] for m, imps in edges.items()}


def test_checkers_report_a_cycle():
    g = _fake({"fiberlab.models.a": [("fiberlab.sampling.b", "f")],
               "fiberlab.sampling.b": [("fiberlab.lobes.c", None)],
               "fiberlab.lobes.c": [("fiberlab.models.a", "g")],
               "fiberlab.frame": []})
    assert find_cycles(g) == [["fiberlab.lobes.c", "fiberlab.models.a", "fiberlab.sampling.b"]]
    assert find_cycles(_fake({"fiberlab.x": [("fiberlab.x", None)]})) == [["fiberlab.x"]]
    assert find_cycles(_fake({"fiberlab.x": [("fiberlab.y", None)], "fiberlab.y": []})) == []


def test_checkers_report_forbidden_edges_and_private_names():
    g = _fake({
        "fiberlab.simulator.tracer": [("fiberlab.models.deon2011", "DEon2011"), ("fiberlab.optics", "f")],
        "fiberlab.lobes.azimuthal": [("fiberlab.models.base", "FiberModel")],
        "fiberlab.sampling.fixed_point": [("fiberlab.models.deon2011", "azimuthal_variance")],
        "fiberlab.analysis.report": [("fiberlab.suite.store", "open_store")],
        "fiberlab.tools.demo": [("fiberlab.cli", "progress_bar")],
        "fiberlab.models.chiang2016": [("mitsuba", None)],
        "fiberlab.models.nonseparable": [("fiberlab.lobes.nusselt", "_phi_tt_gamma")],
        "fiberlab.models.fiberlab2026.model": [("fiberlab.simulator", "simulate_incidences")],
        "fiberlab.tables.fiberlab2026": [("fiberlab.simulator", "simulate_incidences")],  # allowed
        "fiberlab.lobes.nusselt": [("fiberlab.lobes.azimuthal", "_fresnel_at")],   # same package: allowed
        "fiberlab.suite.runner": [("fiberlab.analysis.measures", "MEASURES")],     # allowed
        "fiberlab.render.plugins": [("mitsuba", None)],                            # allowed
        "fiberlab.models.base": [], "fiberlab.models.deon2011": [], "fiberlab.optics": [],
        "fiberlab.lobes.base": [], "fiberlab.suite.store": [], "fiberlab.cli": [],
        "fiberlab.analysis.measures": [],
    })
    bad = forbidden_edges(g)
    for expected in ("fiberlab.simulator.tracer:1 -> fiberlab.models.deon2011",
                     "fiberlab.lobes.azimuthal:1 -> fiberlab.models.base",
                     "fiberlab.sampling.fixed_point:1 -> fiberlab.models.deon2011",
                     "fiberlab.analysis.report:1 -> fiberlab.suite.store",
                     "fiberlab.tools.demo:1 -> fiberlab.cli",
                     "fiberlab.models.chiang2016:1 -> mitsuba",
                     "fiberlab.models.fiberlab2026.model:1 -> fiberlab.simulator"):
        assert any(b.startswith(expected) for b in bad), (expected, bad)
    assert len(bad) == 7, bad
    assert private_imports(g) == ["fiberlab.models.nonseparable:1 imports _phi_tt_gamma from fiberlab.lobes.nusselt"]


def test_the_walk_resolves_relative_and_function_level_imports(tmp_path):
    pkg = tmp_path / "fiberlab"
    (pkg / "lobes").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from .version import __version__\nfrom . import lobes\n")
    (pkg / "version.py").write_text("__version__ = '0'\n")
    (pkg / "lobes" / "__init__.py").write_text("")
    (pkg / "lobes" / "a.py").write_text(
        "import mitsuba.render\nfrom . import b\n\ndef f():\n    from ..version import __version__\n"
        "    from .b import _private\n    import fiberlab.lobes.b as bb\n")
    (pkg / "lobes" / "b.py").write_text("from .. import version\n_private = 1\n")
    g = build_graph(tmp_path)
    assert set(g) == {"fiberlab", "fiberlab.version", "fiberlab.lobes", "fiberlab.lobes.a", "fiberlab.lobes.b"}
    assert {(i.target, i.name) for i in g["fiberlab.lobes.a"]} == {
        ("mitsuba", None), ("fiberlab.lobes.b", None), ("fiberlab.version", "__version__"),
        ("fiberlab.lobes.b", "_private")}
    assert {(i.target, i.name) for i in g["fiberlab"]} == {("fiberlab.version", "__version__"),
                                                            ("fiberlab.lobes", None)}
    assert {(i.target, i.name) for i in g["fiberlab.lobes.b"]} == {("fiberlab.version", None)}
    assert private_imports(g) == []                     # _private is taken inside its package
    assert forbidden_edges(g) == ["fiberlab.lobes.a:1 -> mitsuba: imports Mitsuba outside render/, tools/ "
                                  "and fiberlab/mitsuba.py"]
