"""libLLVM selection: a broken libLLVM gives a clear ImportError, never an abort."""
import glob
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run(code, **env):
    e = {k: v for k, v in os.environ.items() if k not in ("DRJIT_LIBLLVM_PATH", "MI_SHPROD_SKIP_LLVM_CHECK")}
    e.update(env)
    e["PYTHONPATH"] = ROOT
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, timeout=120)


def test_selected_libllvm_is_recent_and_works():
    r = run("import mi_shprod, os; from mi_shprod import _llvm\n"
            "p = os.environ['DRJIT_LIBLLVM_PATH']; print(_llvm.library_version(p))\n"
            "import drjit as dr; from drjit.llvm import Float\n"
            "print(dr.maximum(dr.arange(Float, 4), 2.0))")
    assert r.returncode == 0, r.stderr
    ver = int(r.stdout.split()[0])
    assert ver >= 17
    assert "[2, 2, 2, 3]" in r.stdout


OLD = sorted(glob.glob("/usr/lib/*/libLLVM-1[45].so*"))


@pytest.mark.skipif(not OLD, reason="no libLLVM 14/15 on this machine to test with")
def test_broken_user_libllvm_raises_importerror():
    r = run("import mi_shprod", DRJIT_LIBLLVM_PATH=OLD[0])
    assert r.returncode == 1, (r.returncode, r.stderr)       # an exception, not SIGABRT (-6)
    assert "ImportError" in r.stderr
    assert "needs libLLVM >= 17" in r.stderr and "apt-get install libllvm19" in r.stderr
    assert "version 1" in r.stderr


def test_only_old_libllvm_found_raises_importerror():
    code = ("import importlib.util as u\n"
            f"spec = u.spec_from_file_location('_llvm', {os.path.join(ROOT, 'mi_shprod', '_llvm.py')!r})\n"
            "_llvm = u.module_from_spec(spec); spec.loader.exec_module(_llvm)\n"
            "_llvm.candidates = lambda: [(15, '/usr/lib/x/libLLVM-15.so'), (14, '/usr/lib/x/libLLVM-14.so')]\n"
            "try:\n    _llvm.configure()\nexcept ImportError as e:\n    print('IMPORTERROR', e)\n")
    r = run(code)
    assert r.returncode == 0, r.stderr
    assert "IMPORTERROR" in r.stdout and "version 15" in r.stdout and "libLLVM >= 17" in r.stdout
