"""Shared helpers of the benchmarks: fresh kernel cache, threads, timers, flop
counts, the machine's matmul ceiling and table/CSV output.

First-call (trace + compile) times need :func:`fresh_kernel_cache`: Dr.Jit keeps
compiled kernels on disk (``~/.drjit``) and would otherwise load them from there.
"""
from __future__ import annotations

import csv
import math
import os
import platform
import re
import sys
import tempfile
import time

import numpy as np


# ----------------------------------------------------------------------------- environment

FRESH_ENV = "MI_SHPROD_BENCH_FRESH_CACHE"


def fresh_kernel_cache(keep: bool = False) -> str | None:
    """Give Dr.Jit a new, empty on-disk kernel cache (``DRJIT_CACHE_DIR``).

    Dr.Jit reads ``DRJIT_CACHE_DIR`` when it is imported, and ``import mi_shprod``
    already imports it (the Mitsuba integrator plugin). So when drjit is loaded
    and this process was started as ``python -m mi_shprod.bench ...``, the
    process re-executes itself (``os.execv``, same arguments) with the variable
    set to a new temporary folder, removed at exit. Elsewhere (called from
    Python) it flushes the in-memory cache and warns that first-call times may
    include on-disk cache hits. Returns the folder in use (None: default cache).
    """
    import atexit
    import shutil
    if keep:
        return None
    d = os.environ.get(FRESH_ENV)
    if d and os.environ.get("DRJIT_CACHE_DIR") == d:
        atexit.register(shutil.rmtree, d, True)
        _exit_on_sigterm()
        return d
    if "drjit" not in sys.modules:
        d = tempfile.mkdtemp(prefix="mi_shprod_bench_drjit_cache_")
        os.environ["DRJIT_CACHE_DIR"] = os.environ[FRESH_ENV] = d
        atexit.register(shutil.rmtree, d, True)
        return d
    argv = getattr(sys, "orig_argv", None)
    if argv and "-m" in argv and any(a.startswith("mi_shprod.bench") for a in argv):
        d = tempfile.mkdtemp(prefix="mi_shprod_bench_drjit_cache_")
        os.environ["DRJIT_CACHE_DIR"] = os.environ[FRESH_ENV] = d
        sys.stdout.flush()
        sys.stderr.flush()
        os.execv(sys.executable, argv)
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
    if cache_dir and os.environ.get(FRESH_ENV) == cache_dir and os.path.isdir(cache_dir):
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
    """Evaluate Dr.Jit outputs and wait for them."""
    import drjit as dr
    dr.eval(outs)
    dr.sync_thread()


def timed(fn):
    """(seconds, result) of one call."""
    t0 = time.perf_counter()
    r = fn()
    return time.perf_counter() - t0, r


def timed_cpu(fn):
    """(wall seconds, process CPU seconds (all threads), result) of one call."""
    c0, t0 = time.process_time(), time.perf_counter()
    r = fn()
    t1, c1 = time.perf_counter(), time.process_time()
    return t1 - t0, c1 - c0, r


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


# ----------------------------------------------------------------------------- flop counts

class _Tape:
    """Symbolic op counter with Dr.Jit's simplifications: literal folding, x*1 = x,
    x*0 = 0, x±0 = x, fma with a literal 0/1 operand reduced, and common-
    subexpression elimination (identical op on identical operands is free) and
    dead-code elimination (:meth:`live_flops`). Values are Python floats
    (literals) or integer ids wrapped in ``_V``."""

    def __init__(self, single=True):
        self.table = {}
        self.nodes = {}      # _V -> (cost, operands, stage)
        self.stage = None
        self.n = 0
        self.single = single  # literals are compared after rounding to float32

    def _is(self, a, v):
        return (float(np.float32(a)) if self.single else a) == v

    def new(self):
        self.n += 1
        return _V(self.n)

    def _emit(self, key, cost):
        if self.single:  # Dr.Jit literals are float32: equal after rounding = same operand (CSE)
            key = tuple(float(np.float32(a)) if isinstance(a, float) else a for a in key)
        v = self.table.get(key)
        if v is None:
            v = self.table[key] = self.new()
            self.nodes[v] = (cost, [a for a in key[1:] if isinstance(a, _V)], self.stage)
        return v

    def live_flops(self, roots):
        """{stage: flops} of the ops that the ``roots`` depend on."""
        seen, todo, out = set(), [r for r in roots if isinstance(r, _V)], {}
        while todo:
            v = todo.pop()
            if v in seen or v not in self.nodes:
                continue
            seen.add(v)
            cost, deps, stage = self.nodes[v]
            out[stage] = out.get(stage, 0) + cost
            todo.extend(deps)
        return out

    def mul(self, a, b):
        la, lb = isinstance(a, float), isinstance(b, float)
        if la and lb:
            return a * b
        if (la and self._is(a, 0.0)) or (lb and self._is(b, 0.0)):
            return 0.0
        if la and self._is(a, 1.0):
            return b
        if lb and self._is(b, 1.0):
            return a
        return self._emit(("mul", a, b), 1)

    def add(self, a, b):
        la, lb = isinstance(a, float), isinstance(b, float)
        if la and lb:
            return a + b
        if la and self._is(a, 0.0):
            return b
        if lb and self._is(b, 0.0):
            return a
        return self._emit(("add", a, b), 1)

    def sub(self, a, b):
        la, lb = isinstance(a, float), isinstance(b, float)
        if la and lb:
            return a - b
        if lb and self._is(b, 0.0):
            return a
        if la and self._is(a, 0.0):
            return self.neg(b)
        return self._emit(("sub", a, b), 1)

    def neg(self, a):
        if isinstance(a, float):
            return -a
        return self._emit(("neg", a), 0)

    def fma(self, a, b, c):
        la, lb = isinstance(a, float), isinstance(b, float)
        if la and lb:
            return self.add(a * b, c)
        if (la and self._is(a, 0.0)) or (lb and self._is(b, 0.0)):
            return c
        if la and self._is(a, 1.0):
            return self.add(b, c)
        if lb and self._is(b, 1.0):
            return self.add(a, c)
        if isinstance(c, float) and self._is(c, 0.0):
            return self.mul(a, b)
        return self._emit(("fma", a, b, c), 2)


class _V:
    __slots__ = ("i",)

    def __init__(self, i):
        self.i = i

    def __hash__(self):
        return self.i

    def __eq__(self, o):
        return isinstance(o, _V) and o.i == self.i


def sphgrid_flops(orders, p, t=None, detail=False, single=True):
    """Floating-point operations per lane of :func:`mi_shprod.kernel.sphgrid_soa`
    (no broadcast table, no ``dot``), counted from the kernel's loop structure.

    FMA = 2, mul/add/sub = 1 (negations and gathers are not counted). It replays
    ``row_body`` once on symbolic values (:class:`_Tape`) -- the in-kernel
    Legendre recurrence, the even/odd θ sums of every input, the φ synthesis per
    symmetry orbit (literal trig factors, exact zeros skipped as in the kernel),
    the point-wise product, the orbit analysis and the θ analysis -- with the
    simplifications Dr.Jit applies while tracing (literal folding, x·1, x·0, x±0,
    common-subexpression and dead-code elimination), and multiplies by the ``ceil(N_theta/2)``
    iterations of the row-pair loop. Checked against the LLVM IR of the traced
    kernel by :func:`ir_flops`. Returns the total, or with ``detail`` a dict of
    per-stage totals (plus ``rows``, ``n_theta``, ``n_phi``, ``per_row``).
    ``single``: float32 kernel (Dr.Jit folds a literal that *rounds* to 1 or 0).
    The grid is :func:`mi_shprod.product.resolve_grid`'s (the one the kernel uses).
    """
    from ..kernel import _orbits, _trig
    from ..product import resolve_grid
    from ..sh import _recurrence
    orders = [int(n) for n in orders]
    n_theta, n_phi = resolve_grid(orders, p, t)
    nc = max(orders + [p])
    R = (n_theta + 1) // 2
    integral = p == 1
    T = _Tape(single)

    def stage(name):  # the ops emitted from now on belong to stage ``name``
        T.stage = name

    def lin(terms):  # kernel._lin
        acc = None
        for sg, v in terms:
            if v is None:
                continue
            if acc is None:
                acc = v if sg > 0 else T.neg(v)
            else:
                acc = T.add(acc, v) if sg > 0 else T.sub(acc, v)
        return acc

    def fma_sum(terms):  # kernel._fma_sum
        acc = None
        for a, b in terms:
            if isinstance(a, float) and a == 0.0:
                continue
            acc = T.mul(a, b) if acc is None else T.fma(a, b, acc)
        return 0.0 if acc is None else acc

    x, sn, wa, wb = T.new(), T.new(), T.new(), T.new()      # gathered row constants
    stage("legendre")
    # _legendre_row
    diag, a, b = _recurrence(nc)
    C = {}
    mm = 0.5 / math.sqrt(math.pi)
    for m in range(nc):
        if m > 0:
            mm = T.mul(T.mul(float(diag[m]), sn), mm)
        C[(m, m)] = mm
        if m + 1 < nc:
            C[(m + 1, m)] = T.mul(T.mul(math.sqrt(2 * m + 3), x), mm)
        for l in range(m + 2, nc):
            C[(l, m)] = T.mul(float(a[l, m]), T.sub(T.mul(x, C[(l - 1, m)]),
                                                    T.mul(float(b[l, m]), C[(l - 2, m)])))
    stage("theta_fwd")
    S_in = []
    for n in orders:
        f = [T.new() for _ in range(n * n)]
        sa, sb = {}, {}
        for m in range(-(n - 1), n):
            am = abs(m)
            e = fma_sum([(C[(l, am)], f[l * l + l + m]) for l in range(am, n, 2)])
            od = [(C[(l, am)], f[l * l + l + m]) for l in range(am + 1, n, 2)]
            if od:
                o = fma_sum(od)
                sa[m], sb[m] = T.add(e, o), T.sub(e, o)
            else:
                sa[m] = sb[m] = e
        S_in.append((n, sa, sb))
    # φ stages per orbit
    orbits = _orbits(n_phi)
    row_sum = [None, None]
    Sacc = [{}, {}]
    for j, orb in orbits:
        G = [{}, {}]
        for n, sa, sb in S_in:
            for row, sv in ((0, sa), (1, sb)):
                stage("phi_fwd")
                parts = []
                for par in (0, 1):                       # kernel._synth_orbit
                    A = sv[0] if par == 0 else None
                    B = None
                    for m in (range(2, n, 2) if par == 0 else range(1, n, 2)):
                        c, s_ = _trig(n_phi, j, m)
                        if c:
                            A = T.mul(c, sv[m]) if A is None else T.fma(c, sv[m], A)
                        if s_:
                            B = T.mul(s_, sv[-m]) if B is None else T.fma(s_, sv[-m], B)
                    parts.append((A, B))
                (Ae, Be), (Ao, Bo) = parts
                vals = {}
                for q, ce, co, se, so in orb:
                    v = lin([(ce, Ae), (co, Ao), (se, Be), (so, Bo)])
                    vals[q] = 0.0 if v is None else v
                stage("pointwise")
                for q, v in vals.items():
                    G[row][q] = v if q not in G[row] else T.mul(G[row][q], v)
        stage("phi_inv")
        for row in (0, 1):
            g = G[row] or {q: 1.0 for q, *_ in orb}
            if integral:                                  # kernel._tree_sum
                vals = list(g.values())
                while len(vals) > 1:
                    nxt = [T.add(vals[i], vals[i + 1]) for i in range(0, len(vals) - 1, 2)]
                    if len(vals) % 2:
                        nxt.append(vals[-1])
                    vals = nxt
                rs = row_sum[row]
                row_sum[row] = vals[0] if rs is None else T.add(rs, vals[0])
            else:                                         # kernel._analyse_orbit
                S = Sacc[row]
                CE, CO, SE, SO = (lin([(tt[k], g[tt[0]]) for tt in orb]) for k in (1, 2, 3, 4))
                for m in range(0, p):
                    c, s_ = _trig(n_phi, j, m)
                    if m == 0:
                        c = 1.0
                    v = CE if m % 2 == 0 else CO
                    if c and v is not None:
                        S[m] = T.mul(c, v) if m not in S else T.fma(c, v, S[m])
                    if m:
                        v = SE if m % 2 == 0 else SO
                        if s_ and v is not None:
                            S[-m] = T.mul(s_, v) if -m not in S else T.fma(s_, v, S[-m])
    # θ analysis
    stage("theta_inv")
    qw = 2 * math.pi / n_phi
    accs = [T.new() for _ in range(1 if integral else p * p)]
    roots = list(accs)
    if integral:
        roots = [T.fma(T.mul(wa, qw), row_sum[0], T.fma(T.mul(wb, qw), row_sum[1], accs[0]))]
    else:
        Sa, Sb = Sacc
        for m in range(-(p - 1), p):
            am = abs(m)
            sa_m, sb_m = Sa.get(m, 0.0), Sb.get(m, 0.0)
            Pm = T.add(T.mul(T.mul(wa, qw), sa_m), T.mul(T.mul(wb, qw), sb_m))
            Mm = T.sub(T.mul(T.mul(wa, qw), sa_m), T.mul(T.mul(wb, qw), sb_m))
            for l in range(am, p):
                i = l * l + l + m
                roots[i] = T.fma(C[(l, am)], Pm if (l + am) % 2 == 0 else Mm, roots[i])
    st = {k: 0 for k in ("legendre", "theta_fwd", "phi_fwd", "pointwise", "phi_inv", "theta_inv")}
    st.update(T.live_flops(roots))
    per_row = sum(st.values())
    if not detail:
        return per_row * R
    out = {k: v * R for k, v in st.items()}
    out.update(total=per_row * R, rows=R, n_theta=n_theta, n_phi=n_phi, per_row=per_row)
    return out


_IR_FLOP = re.compile(r"=\s*(fmul|fadd|fsub|fdiv|fneg)\s|@llvm\.(fma|fmuladd)\.")


def ir_flops(ir: str):
    """(loop_body_flops, other_flops) per lane, counted in a Dr.Jit LLVM IR kernel
    (vector instructions; FMA = 2). The loop body is the block(s) between a
    ``*_body:`` label and the matching ``*_end:`` label."""
    body = other = 0
    in_body = False
    for line in ir.splitlines():
        s = line.strip()
        if s.endswith(":") and not s.startswith(";"):
            lab = s[:-1]
            if lab.endswith("_body"):
                in_body = True
            elif lab.endswith("_end") or lab.endswith("_done"):
                in_body = False
            continue
        m = _IR_FLOP.search(s)
        if not m:
            continue
        f = 2 if m.group(2) else (0 if m.group(1) == "fneg" else 1)
        if in_body:
            body += f
        else:
            other += f
    return body, other


def gaunt_flops(n1: int, n2: int, p: int, n3: int | None = None) -> int:
    """Flops per lane of the Gaunt baselines: 2 per nonzero of G[n1, n2, p] (one
    FMA per term, unrolled kernel), plus 2·q² for the final dot with f3 (TPI)."""
    from ..gaunt import gaunt_tensor
    f = 2 * gaunt_tensor(n1, n2, p).nnz
    if n3 is not None:
        f += 2 * min(p, n3) ** 2
    return f


def gaunt_nnz(n1: int, n2: int, p: int) -> int:
    from ..gaunt import gaunt_tensor
    return int(gaunt_tensor(n1, n2, p).nnz)


# ----------------------------------------------------------------------------- output

def fmt(v, spec="{:.3g}"):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return spec.format(v)
    return str(v)


def print_table(rows, cols, file=None, title=None):
    """Plain text table of dict rows restricted to ``cols`` (list of (key, header, spec))."""
    file = file or sys.stdout
    cells = [[h for _, h, _ in cols]]
    for r in rows:
        cells.append([fmt(r.get(k), s) if s else fmt(r.get(k)) for k, _, s in cols])
    w = [max(len(c[i]) for c in cells) for i in range(len(cols))]
    if title:
        print(title, file=file)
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
    import os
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
