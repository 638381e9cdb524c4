"""Shared helpers of the benchmarks: fresh kernel cache, threads, timers, Dr.Jit
array conversion, error statistics, the machine's matmul ceiling and table/CSV output.

Timing (the one set every benchmark uses): :func:`jit_sync` evaluates Dr.Jit
outputs and waits for the device, :func:`synced` wraps a call so that its time
includes the kernels it launches, :func:`timed` / :func:`timed_cpu` time one call,
:func:`best_time` gives the shortest of repeated calls (the steady time), and
:func:`median` the median of recorded times.

First-call (trace + compile) times need :func:`fresh_kernel_cache`: Dr.Jit keeps
compiled kernels on disk (``~/.drjit``) and would otherwise load them from there.
Flop counts live in :mod:`mi_shprod.bench.flops` (re-exported here).
"""
from __future__ import annotations

import csv
import math
import os
import platform
import sys
import tempfile
import time

import numpy as np

from . import flops

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def choice_list(s, allowed=None, what="value", command="bench"):
    """Comma-separated values of an option; names outside ``allowed`` exit with a message
    naming the ``command`` (e.g. 'bench relight') and the accepted values."""
    out = [x.strip() for x in str(s).split(",") if x.strip()]
    if allowed is not None:
        bad = [x for x in out if x not in allowed]
        if bad:
            raise SystemExit(f"{command}: unknown {what} {', '.join(bad)} (choose from {', '.join(allowed)})")
    return out


def parse_res(s, command="bench", option="--res"):
    """``WxH`` -> (W, H) with W, H >= 1, else exit naming the command and option."""
    try:
        w, h = (int(x) for x in str(s).lower().split("x"))
        if w < 1 or h < 1:
            raise ValueError
        return w, h
    except ValueError:
        raise SystemExit(f"{command}: {option} expects WxH, got {s!r}") from None


def median(xs):
    """The median of a sequence, None when empty."""
    return float(np.median(xs)) if len(xs) else None


def error_stats(e):
    """``(mean, max)`` of the finite entries of per-set errors ``e`` (a set whose
    relative error is undefined, NaN, is dropped); ``(None, None)`` when none is finite."""
    e = np.asarray(e, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return None, None
    return float(np.mean(e)), float(np.max(e))


def finite(v):
    """``v`` as a finite float, else None."""
    try:
        x = float(v)
        return x if np.isfinite(x) else None
    except (TypeError, ValueError):
        return None


def z_rotation(angle_deg, axis=(0.0, 0.0, 1.0)):
    """A Mitsuba ``Transform4f`` rotating by ``angle_deg`` about ``axis``."""
    import mitsuba as mi
    return mi.Transform4f().rotate(list(axis), float(angle_deg))

# their former home (tests import them from here)
ir_flops = flops.ir_flops
sphgrid_flops = flops.sphgrid_flops


# ----------------------------------------------------------------------------- environment

_FRESH_DIR = None   # the temporary kernel cache this process made (fresh_kernel_cache)


def fresh_kernel_cache(keep: bool = False) -> str | None:
    """Give Dr.Jit a new, empty on-disk kernel cache (``DRJIT_CACHE_DIR``), so that
    first-call times are real trace + compile times.

    Dr.Jit reads ``DRJIT_CACHE_DIR`` once, when it is imported. ``python -m
    mi_shprod.bench <command>`` imports nothing that loads drjit before the
    command's ``main`` runs (``import mi_shprod`` does not load it), and the
    commands call this function before their first drjit import: it then points
    the variable at a new temporary folder, removed at exit (also on SIGTERM).
    Called after drjit was loaded (e.g. from a Python session), it cannot move the
    cache: it empties the in-memory cache, warns that first calls may load
    kernels from the default on-disk cache, and returns None. ``keep``: do nothing
    (use the default cache). Returns the folder in use (None: the default cache).
    """
    global _FRESH_DIR
    import atexit
    import shutil
    if keep:
        return None
    if _FRESH_DIR and os.environ.get("DRJIT_CACHE_DIR") == _FRESH_DIR:
        return _FRESH_DIR
    if "drjit" not in sys.modules:
        d = tempfile.mkdtemp(prefix="mi_shprod_bench_drjit_cache_")
        os.environ["DRJIT_CACHE_DIR"] = _FRESH_DIR = d
        atexit.register(shutil.rmtree, d, True)
        _exit_on_sigterm()
        return d
    import drjit as dr
    dr.flush_kernel_cache()
    print("warning: drjit was imported before the benchmark could set DRJIT_CACHE_DIR; "
          "first-call times may include on-disk cache hits (run it as python -m mi_shprod.bench)",
          file=sys.stderr)
    return None


def _exit_on_sigterm():
    """SIGTERM -> SystemExit, so that atexit handlers (cache removal) run."""
    import signal
    import threading
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))


def clear_kernel_caches(cache_dir: str | None):
    """Forget every compiled kernel: Dr.Jit's in-memory cache and the files of the
    benchmark's own temporary on-disk cache (``cache_dir``; never ``~/.drjit``).
    Makes the next call of any kernel a real trace + compile."""
    import drjit as dr
    dr.sync_thread()
    dr.flush_kernel_cache()
    if cache_dir and cache_dir == _FRESH_DIR and os.path.isdir(cache_dir):
        for name in os.listdir(cache_dir):
            try:
                os.remove(os.path.join(cache_dir, name))
            except OSError:
                pass


def set_threads(threads: int | None):
    """Dr.Jit thread pool and BLAS threads (threadpoolctl). Returns a note string."""
    import drjit as dr
    notes = []
    if threads is None:
        threads = os.cpu_count() or 1
    dr.set_thread_count(int(threads))
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(int(threads), user_api="blas")
        notes.append(f"BLAS threads={threads} (threadpoolctl)")
    except ImportError:
        notes.append("threadpoolctl missing: BLAS thread count NOT controlled")
    return int(threads), "; ".join(notes)


def blas_info() -> str:
    try:
        from threadpoolctl import threadpool_info
        return ", ".join(f"{d.get('internal_api')} {d.get('version')} ({d.get('num_threads')} thr)"
                         for d in threadpool_info() if d.get("user_api") == "blas") or "unknown"
    except ImportError:
        return "unknown (threadpoolctl missing)"


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def loadavg() -> str:
    try:
        return "%.2f %.2f %.2f" % os.getloadavg()
    except OSError:  # pragma: no cover
        return "n/a"


# ----------------------------------------------------------------------------- timing

def jit_sync(outs):
    """Evaluate Dr.Jit outputs and wait for them; returns ``outs``."""
    import drjit as dr
    dr.eval(outs)
    dr.sync_thread()
    return outs


def synced(fn):
    """``fn`` followed by :func:`jit_sync` of its result (a timing includes the kernel)."""
    def go():
        out = fn()
        jit_sync(out)
        return out
    return go


def timed(fn):
    """(seconds, result) of one call."""
    t0 = time.perf_counter()
    r = fn()
    return time.perf_counter() - t0, r


def best_time(fn, repeat: int = 3) -> float:
    """The shortest wall time (seconds) of ``max(1, repeat)`` calls of ``fn``: its
    steady time once a first call has compiled what it needs (the minimum, not the
    mean, because other jobs on a shared machine only ever add time)."""
    best = math.inf
    for _ in range(max(1, int(repeat))):
        t, _ = timed(fn)
        best = min(best, t)
    return best


def timed_cpu(fn):
    """(wall seconds, process CPU seconds (all threads), result) of one call."""
    c0, t0 = time.process_time(), time.perf_counter()
    r = fn()
    t1, c1 = time.perf_counter(), time.process_time()
    return t1 - t0, c1 - c0, r


def soa(X, Float):
    """numpy ``[N, m]`` -> m evaluated Dr.Jit ``Float`` columns of width N, in
    Dr.Jit-owned memory (precision from ``Float``).

    (``Float(numpy_array)`` maps the numpy memory; the kernel's IR then records
    each input's alignment, so inputs of varying alignment give different kernels
    and recompile on every call. One mapped buffer gathered into m aligned Floats
    avoids that.)
    """
    import drjit as dr
    X = np.asarray(X)
    N, m = X.shape
    dt = np.float64 if dr.type_v(Float) == dr.VarType.Float64 else np.float32
    flat = Float(np.ascontiguousarray(X.T, dtype=dt).ravel())
    idx = dr.arange(dr.uint32_array_t(Float), N)
    cols = [dr.gather(Float, flat, idx + k * N) for k in range(m)]
    dr.eval(cols)
    return cols


def cols_to_numpy(outs):
    """A list of Dr.Jit Floats (SoA result) -> float64 numpy ``[N, len(outs)]``."""
    import drjit as dr
    dr.eval(outs)
    return np.stack([np.asarray(v, dtype=np.float64).reshape(-1) for v in outs], axis=1)


def sgemm_gflops(threads: int, size: int = 2048, repeat: int = 3, cpu: bool = False):
    """Measured float32 matmul rate (numpy sgemm, ``size``² × ``size``²) in GFLOP/s
    with ``threads`` BLAS threads: best wall-clock rate; with ``cpu=True`` the pair
    (wall rate, rate per CPU-second of the process), the latter a per-core rate
    that stays meaningful when other jobs share the cores (use ``threads=1``:
    idle BLAS threads spin and would count)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((size, size), dtype=np.float32)
    b = rng.standard_normal((size, size), dtype=np.float32)
    c = np.empty_like(a)
    try:
        from threadpoolctl import threadpool_limits
        ctx = threadpool_limits(int(threads), user_api="blas")
    except ImportError:
        ctx = None
    try:
        np.matmul(a, b, out=c)  # warm-up
        best, best_cpu = math.inf, math.inf
        for _ in range(repeat):
            c0, t0 = time.process_time(), time.perf_counter()
            np.matmul(a, b, out=c)
            t1, c1 = time.perf_counter(), time.process_time()
            best, best_cpu = min(best, t1 - t0), min(best_cpu, max(c1 - c0, 1e-9))
    finally:
        if ctx is not None:
            ctx.restore_original_limits()
    f = 2.0 * size ** 3 / 1e9
    return (f / best, f / best_cpu) if cpu else f / best


# ----------------------------------------------------------------------------- output

def fmt(v, spec="{:.3g}"):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return spec.format(v)
    return str(v)


def print_table(rows, cols, file=None):
    """Plain text table of dict rows restricted to ``cols`` (list of (key, header, spec))."""
    file = file or sys.stdout
    cells = [[h for _, h, _ in cols]]
    for r in rows:
        cells.append([fmt(r.get(k), s) if s else fmt(r.get(k)) for k, _, s in cols])
    w = [max(len(c[i]) for c in cells) for i in range(len(cols))]
    for i, c in enumerate(cells):
        print("  ".join(x.rjust(w[j]) for j, x in enumerate(c)), file=file)
        if i == 0:
            print("  ".join("-" * w[j] for j in range(len(cols))), file=file)
    file.flush()


def write_csv(path, rows, fields):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})


def progress(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def publish(paths, docs=None):
    """Copy result files into ``docs`` (if given) and print every path written."""
    import shutil
    written = list(paths)
    if docs:
        os.makedirs(docs, exist_ok=True)
        for src in list(paths):
            dst = os.path.join(docs, os.path.basename(src))
            shutil.copyfile(src, dst)
            written.append(dst)
    for w in written:
        print(f"# wrote {w}")
    return written


def tee(file=None):
    """``(buffer, p, f)``: ``f`` is a file-like object writing to ``file`` (default
    stdout) and to ``buffer`` (an ``io.StringIO``) alike, ``p(*args)`` prints to ``f``:
    for a report that is shown and saved."""
    import io
    import sys
    buf = io.StringIO()

    class _Tee:
        def write(self, s):
            (file or sys.stdout).write(s)
            buf.write(s)

        def flush(self):
            (file or sys.stdout).flush()

    f = _Tee()
    return buf, (lambda *a: print(*a, file=f)), f


def add_output_options(ap, quick: dict):
    """The options the scene benchmarks (``render``, ``relight``) share: ``--quick``
    (the settings in ``quick``), ``-o/--out``, ``--docs`` and ``--threads``."""
    import os
    ap.add_argument("--quick", action="store_true",
                    help=f"small run: {', '.join(f'{k}={v}' for k, v in quick.items())}")
    ap.add_argument("-o", "--out", default=os.path.join("out", "bench"), help="output folder (default out/bench)")
    ap.add_argument("--docs", default=None,
                    help="copy CSV/PNG/TXT here (default docs/bench, with --quick: no copy; '' = no copy)")
    ap.add_argument("--threads", type=int, default=None, help="Dr.Jit threads (default: all cores)")


def fill_defaults(args, quick: dict, defaults: dict):
    """Fill the unset options of a benchmark's ``args`` from its ``quick`` or full
    ``defaults``; ``--docs`` defaults to docs/bench for a full run and to no copy
    for ``--quick`` (so the committed full-run tables stay)."""
    import os
    vars(args).update({k: v for k, v in (quick if args.quick else defaults).items() if getattr(args, k) is None})
    if args.docs is None:
        args.docs = "" if args.quick else os.path.join(REPO, "docs", "bench")
    return args


class ChildRun:
    """What :func:`run_in_child` saw: the child's ``result`` (or None), its error text
    ``err``, the last phase it reported (``where``), which limit ended it
    (``limit_by``), its exit code and the wall time."""

    def __init__(self, result, err, where, limit_by, exitcode, seconds):
        self.result, self.err, self.where, self.limit_by = result, err, where, limit_by
        self.exitcode, self.seconds = exitcode, seconds

    def status(self, limits: dict) -> str:
        """The status of a run that gave no result (``limits``: option -> seconds)."""
        if self.err is not None:
            return "error: " + self.err.splitlines()[0][:160]
        if self.exitcode not in (None, 0, -15):
            return f"crashed (exit code {self.exitcode}) in the {self.where}"
        return f"timeout: killed after {self.limit_by} {limits.get(self.limit_by, 0):g} s in the {self.where}"


def run_in_child(target, args, deadline) -> ChildRun:
    """Run ``target(*args, queue)`` in a spawned process that reports ``('phase', name)``,
    then ``('result', value)`` or ``('error', text)`` on the queue. ``deadline(where,
    since, t0)`` -> ``(end time, option name)``: when the run is given up (killed)."""
    import multiprocessing as mp
    import queue as _queue
    import time
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=target, args=(*args, q), daemon=True)
    t0 = time.perf_counter()
    p.start()
    where, since, result, err, limit_by = "start-up", t0, None, None, None
    try:
        while result is None and err is None:
            end, limit_by = deadline(where, since, t0)
            left = end - time.perf_counter()
            if left <= 0:
                break
            try:
                kind, val = q.get(timeout=min(left, 5.0))
            except _queue.Empty:
                if not p.is_alive():
                    break
                continue
            if kind == "phase":
                where, since = val, time.perf_counter()
            elif kind == "result":
                result = val
            else:
                err = val
    finally:
        if result is None and p.is_alive():
            p.terminate()
        p.join(10.0)
        if p.is_alive():    # pragma: no cover
            p.kill()
            p.join(5.0)
    return ChildRun(result, err, where, limit_by, p.exitcode, time.perf_counter() - t0)


def timed_frame(scene, integ, spp, change=None):
    """One frame the way the frame benchmarks time it: ``change()`` (e.g. a pose
    written and ``params.update()``), ``mi.render``, the copy to numpy, all under
    Dr.Jit's kernel history. Returns ``(image, times, history)``: ``times`` holds
    ``update_s`` (the change), ``render_s``, ``image_s`` and ``frame_s`` (wall
    clock of all of it); ``history`` is that frame's kernel history (see
    :func:`mi_shprod.bench.dynamic.kernel_stats`)."""
    import drjit as dr
    import mitsuba as mi
    dr.sync_thread()
    dr.kernel_history_clear()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        t0 = time.perf_counter()
        if change is not None:
            change()
        t1 = time.perf_counter()
        img = mi.render(scene, integrator=integ, spp=spp, seed=0)
        t2 = time.perf_counter()
        arr = np.array(img)
        dr.sync_thread()
        t3 = time.perf_counter()
        hist = dr.kernel_history()
    return arr, dict(update_s=t1 - t0, render_s=t2 - t1, image_s=t3 - t2, frame_s=t3 - t0), hist
