"""The disk cache's location, size cap / LRU eviction and ``python -m mi_shprod cache``
(:mod:`mi_shprod.diskcache`). No rendering: entries are written through
:class:`~mi_shprod.diskcache.Cache` directly."""
import os
import subprocess
import sys

import numpy as np

from mi_shprod import diskcache as C

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def key(i: int) -> str:
    return C.Hasher("test-entry", i).hexdigest()


def put(cache, i, n=50_000, age=None):
    """Save entry ``i`` (``n`` random float32, so every entry has about the same size);
    ``age``: set its mtime that many seconds in the past."""
    p = cache.save(key(i), {"v": np.random.default_rng(i).random(n, dtype=np.float32)}, {"what": "test"})
    assert p and os.path.isfile(p)
    if age is not None:
        t = os.stat(p).st_mtime - age
        os.utime(p, (t, t))
    return p


# ----------------------------------------------------------------------------- location

def test_default_location_rules(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("MI_SHPROD_CACHE", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    assert C.cache_dir() == str(tmp_path / "home" / ".cache" / "mi_shprod")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert C.cache_dir() == str(tmp_path / "xdg" / "mi_shprod")
    monkeypatch.setenv("MI_SHPROD_CACHE", str(tmp_path / "mine"))
    assert C.cache_dir() == str(tmp_path / "mine")
    assert C.cache_dir(str(tmp_path / "prop")) == str(tmp_path / "prop")      # the property wins
    assert C.Cache(str(tmp_path / "prop")).dir == str(tmp_path / "prop")
    monkeypatch.setenv("MI_SHPROD_CACHE", "")                                 # empty = unset
    assert C.cache_dir() == str(tmp_path / "xdg" / "mi_shprod")
    # never the working directory
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert not C.cache_dir().startswith(os.path.join(str(tmp_path), ".cache"))


def test_cap_from_environment(monkeypatch):
    monkeypatch.delenv("MI_SHPROD_CACHE_MAX_MB", raising=False)
    assert C.max_bytes() == 2 << 30
    monkeypatch.setenv("MI_SHPROD_CACHE_MAX_MB", "1.5")
    assert C.max_bytes() == int(1.5 * 2 ** 20)
    monkeypatch.setenv("MI_SHPROD_CACHE_MAX_MB", "0")
    assert C.max_bytes() is None
    monkeypatch.setenv("MI_SHPROD_CACHE_MAX_MB", "lots")
    assert C.max_bytes() == 2 << 30


# ----------------------------------------------------------------------------- eviction

def test_eviction_removes_the_least_recently_used(monkeypatch, tmp_path):
    monkeypatch.delenv("MI_SHPROD_CACHE_MAX_MB", raising=False)
    cache = C.Cache(str(tmp_path / "c"))
    a = put(cache, 1, age=300)            # oldest written ...
    b = put(cache, 2, age=200)
    c = put(cache, 3, age=100)
    assert cache.load(key(1)) is not None            # ... but used now
    size = max(os.path.getsize(p) for p in (a, b, c))
    # room for 3.5 entries: saving a 4th evicts exactly one, the least recently used (b)
    monkeypatch.setenv("MI_SHPROD_CACHE_MAX_MB", repr(3.5 * size / 2 ** 20))
    d = put(cache, 4)
    assert os.path.isfile(a) and os.path.isfile(c) and os.path.isfile(d)
    assert not os.path.exists(b)
    total = sum(s for _, s, _ in C.entries(cache.dir))
    assert total <= C.max_bytes()
    assert cache.load(key(2)) is None and cache.load(key(1)) is not None


def test_eviction_never_removes_the_new_entry(monkeypatch, tmp_path):
    cache = C.Cache(str(tmp_path / "c"))
    old = [put(cache, i, age=100 - i) for i in range(3)]
    monkeypatch.setenv("MI_SHPROD_CACHE_MAX_MB", "0.001")          # smaller than one entry
    new = put(cache, 9)
    assert os.path.isfile(new)
    assert not any(os.path.exists(p) for p in old)
    assert [e[0] for e in C.entries(cache.dir)] == [new]


def test_eviction_counts_references_and_ignores_other_files(monkeypatch, tmp_path):
    d = tmp_path / "c"
    cache = C.Cache(str(d))
    (d / "refs").mkdir()
    ref = d / "refs" / (key(7) + ".npz")
    np.savez(ref, images=np.zeros(60_000, np.float32))
    t = os.stat(ref).st_mtime - 1000
    os.utime(ref, (t, t))
    stranger = d / "notes.npz"                        # not named like an entry
    stranger.write_bytes(b"x" * 500_000)
    os.utime(stranger, (t - 1000, t - 1000))
    monkeypatch.setenv("MI_SHPROD_CACHE_MAX_MB", "0.3")
    new = put(cache, 1)
    assert not ref.exists() and os.path.isfile(new) and stranger.exists()


def test_eviction_tolerates_concurrent_deletion(monkeypatch, tmp_path):
    cache = C.Cache(str(tmp_path / "c"))
    p = put(cache, 1, age=100)
    q = put(cache, 2)
    ghost = os.path.join(cache.dir, key(3)[:2], key(3) + ".npz")   # listed, then gone
    real = C.entries(cache.dir)
    monkeypatch.setattr(C, "entries", lambda _d: [(ghost, 10 ** 6, 0)] + real)
    removed = C.enforce_cap(cache.dir, keep=(q,), cap=os.path.getsize(q) + os.path.getsize(p))
    assert removed == [] and os.path.isfile(p) and os.path.isfile(q)


def test_is_entry(tmp_path):
    k = key(1)
    assert C.is_entry(tmp_path, tmp_path / k[:2] / (k + ".npz"))
    assert C.is_entry(tmp_path, tmp_path / "refs" / (k + ".npz"))
    assert not C.is_entry(tmp_path, tmp_path / "zz" / (k + ".npz"))
    assert not C.is_entry(tmp_path, tmp_path / (k + ".npz"))
    assert not C.is_entry(tmp_path, tmp_path / k[:2] / ".tmp-x.npz")
    assert not C.is_entry(tmp_path, tmp_path / "scenegen" / "teapot_v1.ply")


# ----------------------------------------------------------------------------- the command

def run_cli(*args, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k not in ("MI_SHPROD_CACHE_MAX_MB",)}
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-m", "mi_shprod", "cache", *args], env=env,
                          capture_output=True, text=True, timeout=120)


def test_cache_command_info_and_clear(tmp_path):
    d = tmp_path / "c"
    cache = C.Cache(str(d))
    entries = [put(cache, i, n=1000) for i in range(3)]
    (d / "refs").mkdir()
    ref = d / "refs" / (key(5) + ".npz")
    np.savez(ref, images=np.zeros(10, np.float32))
    keep = [d / "README.txt", d / "other.npz", d / "scenegen" / "teapot_v1.ply",
            d / key(0)[:2] / "not-an-entry.npz", d / "refs" / "notes.txt"]
    for f in keep:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("keep me")

    r = run_cli("--info", "--dir", str(d))
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert str(d) in out
    assert "entries: 4 (3 visibility, 1 reference)" in out
    assert "total size:" in out and "cap: 2048.0 MB" in out
    assert "oldest entry" in out and "newest entry" in out

    r = run_cli("--dir", str(d), env_extra={"MI_SHPROD_CACHE_MAX_MB": "100"})    # --info is the default
    assert r.returncode == 0 and "cap: 100.0 MB ($MI_SHPROD_CACHE_MAX_MB)" in r.stdout

    r = run_cli("--clear", "--dir", str(d))
    assert r.returncode == 0, r.stderr
    for p in entries + [str(ref)]:
        assert not os.path.exists(p)
        assert f"removed {p}" in r.stdout
    assert "cleared" in r.stdout and "4 entries" in r.stdout
    for f in keep:
        assert f.read_text() == "keep me"
    # entry folders left empty are gone, the others stay
    left = sorted(os.listdir(d))
    assert "refs" in left and "scenegen" in left and key(0)[:2] in left
    assert not any(os.path.isdir(d / key(i)[:2]) for i in (1, 2) if key(i)[:2] != key(0)[:2])

    r = run_cli("--info", "--dir", str(d))
    assert r.returncode == 0 and "entries: 0" in r.stdout


def test_cache_command_defaults_to_the_environment_and_errors(tmp_path):
    d = tmp_path / "env-cache"
    put(C.Cache(str(d)), 1, n=100)
    r = run_cli(env_extra={"MI_SHPROD_CACHE": str(d)})
    assert r.returncode == 0 and str(d) in r.stdout and "entries: 1 " in r.stdout

    r = run_cli("--info", "--dir", str(tmp_path / "missing"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and r.stderr.startswith("mi_shprod: ")
    f = tmp_path / "file"
    f.write_text("x")
    r = run_cli("--clear", "--dir", str(f))
    assert r.returncode == 2 and r.stderr.startswith("mi_shprod: ") and f.exists()
    r = run_cli("--info", "--clear")
    assert r.returncode == 2                                    # argparse: not both
