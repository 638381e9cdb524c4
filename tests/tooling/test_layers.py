"""The package's layers, checked: the maths core imports no Mitsuba and nothing
from the subpackages; the Mitsuba layer (prt) imports no tooling; no import cycles,
counting imports inside functions."""
import ast
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PKG = os.path.join(ROOT, "mi_shprod")
SUBPACKAGES = ("prt", "validation", "bench", "scenegen")
TOOLING = ("validation", "bench", "scenegen", "cli", "__main__")


def _modules():
    out = {}
    for dirpath, _, files in os.walk(PKG):
        for f in files:
            if f.endswith(".py"):
                rel = os.path.relpath(os.path.join(dirpath, f), ROOT)[:-3].replace(os.sep, ".")
                out[rel[:-len(".__init__")] if rel.endswith(".__init__") else rel] = os.path.join(dirpath, f)
    return out


def _imports(name, path):
    """Every module an explicit import statement in ``path`` names (anywhere in the file)."""
    is_pkg = path.endswith("__init__.py")
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parent = base[:len(base) - node.level + 1]
                mod = ".".join(parent + ([node.module] if node.module else []))
            else:
                mod = node.module
            found.add(mod)
            for a in node.names:            # "from . import x" names a module x
                found.add(f"{mod}.{a.name}")
    return found


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    return {m: {i for i in _imports(m, p) if i in mods or i.split(".")[0] == "mitsuba"}
            for m, p in mods.items()}


def _layer(mod):
    parts = mod.split(".")
    if len(parts) == 1:
        return "core"
    return parts[1] if parts[1] in SUBPACKAGES + ("cli", "__main__") else "core"


def test_core_imports_no_mitsuba_and_no_subpackage(graph):
    bad = {m: sorted(i for i in deps if i.startswith("mitsuba") or _layer(i) != "core")
           for m, deps in graph.items() if _layer(m) == "core"}
    assert not {m: d for m, d in bad.items() if d}


def test_prt_imports_no_tooling(graph):
    bad = {m: sorted(i for i in deps if _layer(i) in TOOLING)
           for m, deps in graph.items() if _layer(m) == "prt"}
    assert not {m: d for m, d in bad.items() if d}


def test_no_import_cycles(graph):
    mods = {m: {d for d in deps if not d.startswith("mitsuba")} for m, deps in graph.items()}
    # a package's own __init__ re-exporting its modules is not a cycle with them
    edges = {m: {d for d in deps if d != m and not d.startswith(m + ".")} for m, deps in mods.items()}
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in edges.get(m, ()):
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


def test_importing_the_core_does_not_import_mitsuba():
    code = ("import sys, mi_shprod, mi_shprod.product, mi_shprod.kernel, mi_shprod.sh, "
            "mi_shprod.resolution, mi_shprod.baselines\n"
            "import numpy as np\n"
            "f = np.random.default_rng(0).uniform(-1, 1, (4, 9))\n"
            "mi_shprod.product_integral(f, f, f)\n"
            "print('mitsuba' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYTHONPATH=ROOT), cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False"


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
