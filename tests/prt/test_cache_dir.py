"""The disk cache's location, size cap / LRU eviction, leftover temporary files of
killed writes, where its warnings go, and ``python -m mi_shprod cache``
(:mod:`mi_shprod.diskcache`). No rendering: entries are written through
:class:`~mi_shprod.diskcache.Cache` directly."""
import os
import subprocess
import sys

import numpy as np
import pytest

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
    assert r.stderr.strip().count("\n") == 0
    assert r.stderr.startswith(f"mi_shprod cache: error: cache directory not found: {tmp_path / 'missing'}")
    f = tmp_path / "file"
    f.write_text("x")
    r = run_cli("--clear", "--dir", str(f))
    assert r.returncode == 2 and r.stderr.startswith("mi_shprod cache: error: ") and f.exists()
    r = run_cli("--info", "--clear")
    assert r.returncode == 2                                    # argparse: not both


# ----------------------------------------------------------------------------- killed writes

def leftover(folder, name, size, age):
    """A temporary file as a killed write leaves it: ``size`` bytes, mtime ``age`` s ago."""
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_bytes(b"\0" * size)
    t = os.stat(p).st_mtime - age
    os.utime(p, (t, t))
    return p


def test_stale_temporary_files_are_removed_and_fresh_ones_count_against_the_cap(monkeypatch, tmp_path):
    monkeypatch.delenv("MI_SHPROD_CACHE_MAX_MB", raising=False)
    d = tmp_path / "c"
    cache = C.Cache(str(d))
    a = put(cache, 1, age=50)
    k = key(1)
    stale = leftover(d / k[:2], ".tmp-abc123_x.npz", 300_000, C.TMP_GRACE_S + 60)
    stale_ref = leftover(d / "refs", key(2) + ".npz.tmp4242.npz", 300_000, C.TMP_GRACE_S + 60)
    fresh = leftover(d / key(3)[:2], ".tmp-zz9.npz", 400_000, 5)
    stranger = leftover(d / k[:2], "notes.tmp", 10, 10 * C.TMP_GRACE_S)         # not a temporary file
    assert {p for p, _, _ in C.temporaries(str(d))} == {str(stale), str(stale_ref), str(fresh)}
    # entry a + the fresh temporary file exceed a cap of (size a + 100 kB): a goes, fresh stays
    size_a = os.path.getsize(a)
    monkeypatch.setenv("MI_SHPROD_CACHE_MAX_MB", repr((size_a + 300_000) / 2 ** 20))
    b = put(cache, 4)                                  # the save runs enforce_cap
    assert not stale.exists() and not stale_ref.exists()
    assert fresh.exists() and stranger.exists() and os.path.isfile(b)
    assert not os.path.exists(a)                       # a + b + fresh > cap; b is kept
    total = sum(n for _, n, _ in C.entries(str(d))) + sum(n for _, n, _ in C.temporaries(str(d)))
    assert total == os.path.getsize(b) + 400_000


def test_enforce_cap_without_a_cap_still_removes_stale_temporaries(tmp_path):
    d = tmp_path / "c"
    stale = leftover(d / "ab", ".tmp-q1.npz", 1000, 2 * C.TMP_GRACE_S)
    fresh = leftover(d / "ab", ".tmp-q2.npz", 1000, 0)
    assert C.enforce_cap(str(d), cap=None) == [str(stale)]
    assert fresh.exists()
    assert C.enforce_cap(str(d), cap=None, grace_s=0) == [str(fresh)]


def test_cache_command_lists_and_clears_temporary_files(tmp_path):
    d = tmp_path / "c"
    put(C.Cache(str(d)), 1, n=100)
    old = leftover(d / key(1)[:2], ".tmp-old1.npz", 2 * 2 ** 20, 2 * C.TMP_GRACE_S)
    new = leftover(d / "refs", key(5) + ".npz.tmp77.npz", 2 ** 20, 1)
    r = run_cli("--info", "--dir", str(d))
    assert r.returncode == 0, r.stderr
    assert "entries: 1 (1 visibility, 0 reference)" in r.stdout
    assert "temporary files of interrupted writes: 2, 3.0 MB" in r.stdout
    lines = r.stdout.splitlines()
    assert any(str(old) in ln and "2.0 MB" in ln and "removed by the next save" in ln for ln in lines)
    assert any(str(new) in ln and "1.0 MB" in ln and "write in progress" in ln for ln in lines)
    r = run_cli("--clear", "--dir", str(d))
    assert r.returncode == 0, r.stderr
    assert f"removed {old}" in r.stdout and f"removed {new}" in r.stdout
    assert "1 entries, 2 temporary files" in r.stdout
    assert not old.exists() and not new.exists()
    assert C.entries(str(d)) == [] and C.temporaries(str(d)) == []


def test_a_save_whose_temporary_file_was_cleared_skips_that_entry_only(tmp_path, monkeypatch):
    cache = C.Cache(str(tmp_path / "c"))
    real = os.replace

    def cleared_meanwhile(src, dst):          # `cache --clear` ran between the write and the rename
        os.unlink(src)
        return real(src, dst)

    monkeypatch.setattr(C.os, "replace", cleared_meanwhile)
    assert cache.save(key(1), {"v": np.zeros(4)}) is None
    monkeypatch.setattr(C.os, "replace", real)
    assert cache.enabled and cache.save(key(2), {"v": np.zeros(4)}) is not None


# ----------------------------------------------------------------------------- where warnings go

@pytest.fixture
def mitsuba_log(mi_variant, monkeypatch):
    """The messages sent to Mitsuba's logger (``mi.Log``), as (level, text)."""
    import mitsuba as mi
    import mi_shprod.prt.common.logs  # noqa: F401  (installs the forwarding)
    sent = []
    monkeypatch.setattr(mi, "Log", lambda level, text: sent.append((level, text)))
    return sent


def test_a_corrupt_entry_warns_through_mitsubas_logger_once(tmp_path, mitsuba_log, capsys):
    import importlib
    import mitsuba as mi
    from mi_shprod.prt.common import logs
    importlib.reload(logs)                    # a second import adds no second handler
    cache = C.Cache(str(tmp_path / "c"))
    p = put(cache, 1, n=100)
    with open(p, "r+b") as f:
        f.write(b"garbage!")                  # no longer a zip file
    assert cache.load(key(1)) is None
    warns = [t for lvl, t in mitsuba_log if lvl == mi.LogLevel.Warn]
    assert len(warns) == 1 and p in warns[0] and "invalid" in warns[0] and "recomputing" in warns[0]
    assert "invalid" not in capsys.readouterr().err                     # not on stderr as well


def test_a_bad_cap_warns_through_mitsubas_logger(monkeypatch, mitsuba_log):
    import mitsuba as mi
    monkeypatch.setenv("MI_SHPROD_CACHE_MAX_MB", "lots")
    assert C.max_bytes() == C.DEFAULT_MAX_BYTES
    assert [(lvl, "'lots'" in t and "MI_SHPROD_CACHE_MAX_MB" in t) for lvl, t in mitsuba_log] == \
        [(mi.LogLevel.Warn, True)]


def test_without_a_variant_cache_warnings_go_to_stderr_once(tmp_path):
    code = ("import mi_shprod.prt.common.logs, mi_shprod.diskcache as C\n"
            "import mitsuba as mi\n"
            "assert mi.variant() is None\n"
            "print(C.max_bytes())\n")
    env = dict(os.environ, PYTHONPATH=ROOT, MI_SHPROD_CACHE_MAX_MB="-3")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("mi_shprod: warning: shprt: $MI_SHPROD_CACHE_MAX_MB='-3'"), \
        r.stderr
    r = run_cli("--info", "--dir", str(tmp_path), env_extra={"MI_SHPROD_CACHE_MAX_MB": "lots"})
    assert r.returncode == 0 and r.stderr.count("MI_SHPROD_CACHE_MAX_MB='lots'") == 1, r.stderr


def test_write_atomically_leaves_no_partial_file(tmp_path):
    """A failed write removes its temporary file and keeps the old content; a good
    one replaces the file whole (the temporary file has the target's extension)."""
    target = tmp_path / "out.npz"
    target.write_bytes(b"old")
    seen = []

    def bad(tmp):
        seen.append(tmp)
        with open(tmp, "wb") as f:
            f.write(b"half")
        raise OSError("disk full")
    with pytest.raises(OSError, match="disk full"):
        C.write_atomically(str(target), bad)
    assert target.read_bytes() == b"old" and not os.path.exists(seen[0])
    assert seen[0].endswith(".npz") and os.path.dirname(seen[0]) == str(tmp_path)
    C.write_atomically(target, lambda tmp: open(tmp, "wb").write(b"new"))
    assert target.read_bytes() == b"new" and sorted(os.listdir(tmp_path)) == ["out.npz"]
