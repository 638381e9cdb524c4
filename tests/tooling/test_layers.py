"""The package's layers, checked on every import the source can make.

Rules: the maths core imports no Mitsuba and nothing from the subpackages; the
Mitsuba layer (prt) imports no tooling; inside prt each stage imports only the
stages below it; no import cycles.

"Every import" means: ``import`` / ``from ... import`` statements anywhere in a
file (inside functions too), and the dynamic imports ``importlib.import_module``,
``__import__`` and ``runpy.run_module`` whose target is a string literal (relative
ones resolved). A dynamic import whose target the scan cannot read fails the test
unless :data:`UNREADABLE` lists it with a reason and the modules it may import (which
then enter the graph like any other import). An edge that breaks a layer rule on
purpose must be listed in :data:`SANCTIONED`, with the reason; the tests check that
each such edge still exists and is only ever taken inside a function.
"""
import ast
import os
import subprocess
import sys
from dataclasses import dataclass

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PKG = os.path.join(ROOT, "mi_shprod")
SUBPACKAGES = ("prt", "validation", "bench", "scenegen")
TOP_TOOLING = ("cli", "cli_fit", "__main__")        # tooling modules at the package's top
TOOLING = ("validation", "bench", "scenegen") + TOP_TOOLING

# prt's stages, bottom to top; a stage imports only the stages listed for it (and the
# core). "top" is prt/__init__, prt/integrator, prt/passes, prt/transfer_io.
PRT_STAGES = {
    "common": {"common"},
    "lighting": {"common", "lighting"},
    "transfer": {"common", "transfer"},
    "plan": {"common", "lighting", "transfer", "plan"},
    "shading": {"common", "lighting", "transfer", "plan", "shading"},
    "top": {"common", "lighting", "transfer", "plan", "shading", "top"},
}

# Edges that break a layer rule on purpose: (importer, imported) -> why.
SANCTIONED = {
    ("mi_shprod._register", "mi_shprod.prt"):
        "`import mi_shprod` makes <integrator type='shprt'> available without importing Mitsuba: "
        "_register imports mi_shprod.prt (which registers shprt) only inside the import hook that "
        "runs right after `import mitsuba`, or at once when Mitsuba is already imported; importing "
        "the core alone never loads prt (test_importing_the_core_does_not_import_mitsuba).",
}


def _bench_commands():
    from mi_shprod.bench.__main__ import COMMANDS       # no drjit, no Mitsuba
    return {mod for mod, _ in COMMANDS.values()}


# Dynamic imports whose target is not a literal: (importer, source of the target
# expression) -> (why, a function returning the modules it may import).
UNREADABLE = {
    ("mi_shprod.bench.__main__", "COMMANDS[cmd][0]"):
        ("the benchmark dispatcher imports the chosen command's module only when it runs, so "
         "that the command can configure Dr.Jit before drjit loads; the modules are the "
         "string literals of COMMANDS", _bench_commands),
}


@dataclass(frozen=True)
class Edge:
    target: str
    line: int
    dynamic: bool          # importlib.import_module / __import__ / runpy.run_module
    in_function: bool      # inside a def (runs when called, not at import)


def _modules():
    out = {}
    for dirpath, _, files in os.walk(PKG):
        for f in files:
            if f.endswith(".py"):
                rel = os.path.relpath(os.path.join(dirpath, f), ROOT)[:-3].replace(os.sep, ".")
                out[rel[:-len(".__init__")] if rel.endswith(".__init__") else rel] = os.path.join(dirpath, f)
    return out


def _resolve(target, level, package):
    """``target`` imported with relative ``level`` from ``package`` (a dotted name)."""
    if not level:
        return target
    base = package.split(".")
    base = base[:len(base) - level + 1]
    return ".".join(base + ([target] if target else []))


def scan(name, source, is_pkg):
    """The imports of module ``name`` (source text): (edges, unreadable), ``unreadable``
    being ``(line, source of the target expression)`` of dynamic imports whose target
    is not a string literal."""
    tree = ast.parse(source)
    package = name if is_pkg else name.rpartition(".")[0]
    edges, unreadable = [], []
    importlib_names, import_module_names, runpy_names, run_module_names = {"importlib"}, set(), set(), set()
    for node in ast.walk(tree):                  # what the names of importlib / runpy are bound to
        if isinstance(node, ast.Import):
            for a in node.names:
                top = a.name.split(".")[0]
                bound = a.asname if a.asname and a.name in ("importlib", "runpy") else top
                if a.name == "importlib" or top == "importlib":
                    importlib_names.add(bound)
                if a.name == "runpy":
                    runpy_names.add(bound)
        elif isinstance(node, ast.ImportFrom) and not node.level:
            for a in node.names:
                if node.module == "importlib" and a.name == "import_module":
                    import_module_names.add(a.asname or a.name)
                if node.module == "runpy" and a.name == "run_module":
                    run_module_names.add(a.asname or a.name)

    def kind_of(call):
        f = call.func
        if isinstance(f, ast.Name):
            if f.id in import_module_names:
                return "import_module"
            if f.id in run_module_names:
                return "run_module"
            if f.id == "__import__":
                return "__import__"
        elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
            if f.value.id in importlib_names and f.attr in ("import_module", "__import__"):
                return f.attr
            if f.value.id in runpy_names and f.attr == "run_module":
                return "run_module"
            if f.value.id == "builtins" and f.attr == "__import__":
                return "__import__"
        return None

    def arg(call, pos, kw):
        if len(call.args) > pos:
            return call.args[pos]
        return next((k.value for k in call.keywords if k.arg == kw), None)

    def literal(node, types=(str,)):
        return node.value if isinstance(node, ast.Constant) and isinstance(node.value, types) else None

    def visit(node, in_function):
        if isinstance(node, ast.Import):
            edges.extend(Edge(a.name, node.lineno, False, in_function) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            mod = _resolve(node.module, node.level, package)
            edges.append(Edge(mod, node.lineno, False, in_function))
            # "from . import x" names a module x
            edges.extend(Edge(f"{mod}.{a.name}", node.lineno, False, in_function) for a in node.names)
        elif isinstance(node, ast.Call) and (kind := kind_of(node)):
            target_node = arg(node, 0, "mod_name" if kind == "run_module" else "name")
            target = literal(target_node)
            if kind == "import_module" and target is not None and target.startswith("."):
                pkg_node = arg(node, 1, "package")
                pkg = literal(pkg_node)
                if pkg is None and isinstance(pkg_node, ast.Name) and pkg_node.id in ("__package__", "__name__"):
                    pkg = package if pkg_node.id == "__package__" else name
                level = len(target) - len(target.lstrip("."))
                target = None if pkg is None else _resolve(target[level:], level, pkg)
            elif kind == "__import__" and target is not None:
                level_node = arg(node, 4, "level")
                level = 0 if level_node is None else literal(level_node, (int,))
                from_node = arg(node, 3, "fromlist")
                if level is None:
                    target = None
                else:
                    target = _resolve(target, level, package)
                    if isinstance(from_node, (ast.List, ast.Tuple)):
                        names = [literal(e) for e in from_node.elts]
                        if None in names:
                            target = None
                        else:
                            edges.extend(Edge(f"{target}.{n}", node.lineno, True, in_function) for n in names)
                    elif from_node is not None and not (isinstance(from_node, ast.Constant) and from_node.value is None):
                        target = None
            if target is None:
                unreadable.append((node.lineno, ast.unparse(target_node) if target_node is not None else "<none>"))
            else:
                edges.append(Edge(target, node.lineno, True, in_function))
        inner = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(tree, False)
    return edges, unreadable


@pytest.fixture(scope="module")
def scanned():
    mods = _modules()
    out = {}
    for m, p in mods.items():
        with open(p, encoding="utf-8") as f:
            out[m] = scan(m, f.read(), p.endswith("__init__.py"))
    return out


@pytest.fixture(scope="module")
def edges(scanned):
    """module -> its Edges into the package or Mitsuba, the listed unreadable ones included."""
    mods = set(scanned)
    out = {}
    for m, (es, unreadable) in scanned.items():
        es = list(es)
        for line, src in unreadable:
            if (m, src) in UNREADABLE:
                es.extend(Edge(t, line, True, True) for t in UNREADABLE[(m, src)][1]())
        out[m] = [e for e in es if e.target in mods or e.target.split(".")[0] == "mitsuba"]
    return out


@pytest.fixture(scope="module")
def graph(edges):
    return {m: {e.target for e in es} for m, es in edges.items()}


def _layer(mod):
    parts = mod.split(".")
    if len(parts) == 1:
        return "core"
    return parts[1] if parts[1] in SUBPACKAGES + TOP_TOOLING else "core"


def _stage(mod):
    """prt stage of a module under mi_shprod.prt ('top' for the package and its top modules)."""
    parts = mod.split(".")
    return parts[2] if len(parts) >= 3 and parts[2] in PRT_STAGES and parts[2] != "top" else "top"


def _violations(graph, rule):
    bad = {}
    for m, deps in graph.items():
        for d in deps:
            if rule(m, d) and (m, d) not in SANCTIONED:
                bad.setdefault(m, []).append(d)
    return {m: sorted(d) for m, d in bad.items()}


# --------------------------------------------------------------------------- the scanner
def test_scanner_sees_dynamic_imports():
    src = '''
import importlib
import importlib as il
from importlib import import_module as im
import runpy
def f(name):
    importlib.import_module("mi_shprod.a")
    il.import_module(".b", __package__)
    im(".c", package="mi_shprod.x")
    __import__("mi_shprod.d", fromlist=["e"])
    __import__("f", globals(), locals(), [], 1)
    runpy.run_module("mi_shprod.g")
    importlib.import_module(name)
    importlib.import_module(".h", pkg)
    __import__("mi_shprod.i", fromlist=[name])
'''
    es, unreadable = scan("mi_shprod.p.q", src, is_pkg=False)
    dyn = {e.target for e in es if e.dynamic}
    assert dyn == {"mi_shprod.a", "mi_shprod.p.b", "mi_shprod.x.c", "mi_shprod.d", "mi_shprod.d.e",
                   "mi_shprod.p.f", "mi_shprod.g"}
    assert all(e.in_function for e in es if e.dynamic)
    assert sorted(s for _, s in unreadable) == ["'.h'", "'mi_shprod.i'", "name"]
    static = {e.target: e.in_function for e in es if not e.dynamic}
    assert static["importlib"] is False and static["runpy"] is False


def test_scanner_resolves_relative_static_imports():
    src = "from . import a\nfrom ..b import c\ndef f():\n    from ...d import e\n"
    es, _ = scan("mi_shprod.prt.plan", src, is_pkg=True)
    got = {(e.target, e.in_function) for e in es}
    assert {("mi_shprod.prt.plan", False), ("mi_shprod.prt.plan.a", False), ("mi_shprod.prt.b", False),
            ("mi_shprod.d", True), ("mi_shprod.d.e", True)} <= got


def test_every_dynamic_import_is_readable_or_listed(scanned):
    found = {(m, src) for m, (_, unreadable) in scanned.items() for _, src in unreadable}
    unlisted = sorted(found - set(UNREADABLE))
    assert not unlisted, f"dynamic imports whose target the layer test cannot read: {unlisted}"
    stale = sorted(set(UNREADABLE) - found)
    assert not stale, f"UNREADABLE lists imports that no longer exist: {stale}"
    for key, (why, targets) in UNREADABLE.items():
        assert why and targets(), key


def test_register_reaches_prt_and_the_edge_is_seen(graph):
    """The scan sees _register's importlib.import_module("mi_shprod.prt")."""
    assert "mi_shprod.prt" in graph["mi_shprod._register"]


# --------------------------------------------------------------------------- the rules
def test_core_imports_no_mitsuba_and_no_subpackage(graph):
    bad = _violations(graph, lambda m, d: _layer(m) == "core" and (d.startswith("mitsuba") or _layer(d) != "core"))
    assert not bad, bad


def test_sanctioned_edges_exist_and_run_only_when_called(edges):
    for (m, d), why in SANCTIONED.items():
        taken = [e for e in edges.get(m, []) if e.target == d]
        assert taken, f"SANCTIONED lists {m} -> {d}, which no longer exists: remove it"
        assert all(e.in_function for e in taken), f"{m} -> {d} is taken at import time (line " \
            f"{[e.line for e in taken if not e.in_function]}); only a call may take it ({why})"


def test_prt_imports_no_tooling(graph):
    bad = _violations(graph, lambda m, d: _layer(m) == "prt" and _layer(d) in TOOLING)
    assert not bad, bad


def test_prt_stages_import_only_the_stages_below(graph):
    """common <- lighting, transfer <- plan <- shading <- integrator/passes/transfer_io."""
    def breaks(m, d):
        if _layer(m) != "prt" or _layer(d) != "prt":
            return False
        return _stage(d) not in PRT_STAGES[_stage(m)]
    bad = _violations(graph, breaks)
    assert not bad, {m: [f"{d} ({_stage(d)})" for d in ds] for m, ds in bad.items()}


def test_stage_of():
    assert _stage("mi_shprod.prt") == "top"
    assert _stage("mi_shprod.prt.integrator") == "top"
    assert _stage("mi_shprod.prt.passes") == "top"
    assert _stage("mi_shprod.prt.plan") == "plan"
    assert _stage("mi_shprod.prt.plan.frame") == "plan"
    assert _stage("mi_shprod.prt.common.device") == "common"


def test_no_import_cycles(graph):
    mods = {m: {d for d in deps if not d.startswith("mitsuba")} for m, deps in graph.items()}
    # a package's own __init__ re-exporting its modules is not a cycle with them
    edges = {m: {d for d in deps if d != m and not d.startswith(m + ".")} for m, deps in mods.items()}
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(edges.get(m, ())):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)
    assert not cycles, cycles


# --------------------------------------------------------------------------- at run time
def test_importing_the_core_does_not_import_mitsuba():
    code = ("import sys, mi_shprod, mi_shprod.product, mi_shprod.kernel, mi_shprod.sh, "
            "mi_shprod.resolution, mi_shprod.baselines\n"
            "import numpy as np\n"
            "f = np.random.default_rng(0).uniform(-1, 1, (4, 9))\n"
            "mi_shprod.product_integral(f, f, f)\n"
            "print('mitsuba' in sys.modules, 'mi_shprod.prt' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYTHONPATH=ROOT), cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False False"


def test_shprt_registers_when_mitsuba_is_imported_after_the_package():
    code = ("import mi_shprod\nimport mitsuba as mi\nmi.set_variant('llvm_ad_rgb')\n"
            "print(type(mi.load_dict({'type': 'shprt'})).__name__)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYTHONPATH=ROOT), cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "SHPRTIntegrator" in r.stdout


def test_no_module_is_too_long():
    long = {m: n for m, p in _modules().items()
            if (n := sum(1 for _ in open(p, encoding="utf-8"))) > 650 and "teapot_data" not in m}
    assert not long, long
