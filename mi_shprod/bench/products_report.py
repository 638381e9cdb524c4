"""Tables and figure of ``bench products``: the main table, the summary of speedups,
``products.csv`` and ``products.png`` (:func:`report`, :func:`plot_rows`), from the
rows of :mod:`mi_shprod.bench.products`."""
from __future__ import annotations

import os
import sys

from . import common

# single-core C++ reference numbers for the truncated triple product (SHFFT and Gaunt peers, this machine kind), in µs
ANCHOR_SHFFT_US = {5: 2.3, 8: 3.0, 10: 7.5, 12: 9.8, 15: 18.9}
ANCHOR_GAUNT_CPP_US = {5: 0.78, 8: 9.0, 10: 28.0, 12: 69.0, 15: 215.0}

FIELDS = ["task", "k", "n", "p", "t", "n_theta", "n_phi", "method", "kernel", "lanes", "threads",
          "first_lanes", "first_call_s", "compile_s", "steady_s", "repeats", "cpu_util", "products_per_s",
          "us_per_product", "us_per_product_core", "cpu_us_per_product", "flops_per_product", "flops_ir", "gflops",
          "sgemm_gflops", "pct_sgemm", "gflops_per_cpu_s", "sgemm1_gflops_per_cpu_s", "pct_sgemm_core", "rel_err", "speedup_vs_gaunt", "speedup_vs_numpy",
          "speedup_vs_recursive", "speedup_vs_gaunt_unrolled", "shfft_cpp_us", "gaunt_cpp_us", "note"]


MAIN_COLS = [("task", "task", None), ("n", "n", None), ("method", "method", None),
             ("kernel", "kernel", None), ("lanes", "lanes", None),
             ("first_call_s", "first[s]", "{:.3f}"), ("compile_s", "compile[s]", "{:.3f}"),
             ("steady_s", "steady[s]", "{:.4g}"), ("cpu_util", "cpu", "{:.2f}"),
             ("products_per_s", "prod/s", "{:.3g}"),
             ("us_per_product", "us/prod", "{:.4g}"), ("us_per_product_core", "us/prod*core", "{:.4g}"),
             ("cpu_us_per_product", "cpu-us/prod", "{:.4g}"),
             ("flops_per_product", "flop/prod", None), ("gflops", "GFLOP/s", "{:.3g}"),
             ("pct_sgemm", "%sgemm", "{:.1f}"), ("gflops_per_cpu_s", "GFLOP/cpu-s", "{:.3g}"),
             ("pct_sgemm_core", "%sgemm/core", "{:.1f}"), ("rel_err", "rel_err", "{:.1e}")]

SUM_COLS = [("task", "task", None), ("n", "n", None),
            ("sph", "SphGrid us*core", "{:.4g}"), ("gaunt", "Gaunt us*core", "{:.4g}"),
            ("recursive", "recursive us*core", "{:.4g}"), ("numpy", "numpy us*core", "{:.4g}"),
            ("vs_gaunt", "Sph vs Gaunt", "{:.3g}x"), ("vs_rec", "Sph vs recursive", "{:.3g}x"),
            ("vs_numpy", "Sph vs numpy", "{:.3g}x"),
            ("shfft", "SHFFT C++ us (1 core)", "{:.3g}"), ("gcpp", "Gaunt C++ us (1 core)", "{:.3g}"),
            ("vs_shfft", "SHFFT/Sph", "{:.3g}x"), ("vs_gcpp", "GauntC++/Sph", "{:.3g}x"),
            ("sph_cpu", "Sph cpu-us", "{:.4g}"), ("vs_gaunt_cpu", "Sph vs Gaunt (cpu)", "{:.3g}x"),
            ("vs_numpy_cpu", "Sph vs numpy (cpu)", "{:.3g}x"), ("vs_shfft_cpu", "SHFFT/Sph (cpu)", "{:.3g}x")]


def summary_rows(rows):
    by = {(r["task"], r["n"], r["method"]): r for r in rows}
    keys = sorted({(r["task"], r["n"]) for r in rows}, key=lambda k: (k[0] != "TP", k[1]))
    out = []
    for task, n in keys:
        g = lambda m: by[(task, n, m)]["us_per_product_core"] if (task, n, m) in by else None  # noqa: E731
        gc = lambda m: by[(task, n, m)]["cpu_us_per_product"] if (task, n, m) in by else None  # noqa: E731
        sph = g("sphgrid")
        d = dict(task=task, n=n, sph=sph, gaunt=g("gaunt"), recursive=g("recursive"), numpy=g("numpy"),
                 gaunt_unrolled=g("gaunt_unrolled"))
        if sph:
            d["vs_gaunt"] = d["gaunt"] / sph if d["gaunt"] else None
            d["vs_rec"] = d["recursive"] / sph if d["recursive"] else None
            d["vs_numpy"] = d["numpy"] / sph if d["numpy"] else None
            d["vs_gu"] = d["gaunt_unrolled"] / sph if d["gaunt_unrolled"] else None
        d["sph_cpu"], d["gaunt_cpu"], d["numpy_cpu"] = gc("sphgrid"), gc("gaunt"), gc("numpy")
        if d["sph_cpu"]:
            d["vs_gaunt_cpu"] = d["gaunt_cpu"] / d["sph_cpu"] if d["gaunt_cpu"] else None
            d["vs_numpy_cpu"] = d["numpy_cpu"] / d["sph_cpu"] if d["numpy_cpu"] else None
        if task == "TP":
            d["shfft"], d["gcpp"] = ANCHOR_SHFFT_US.get(n), ANCHOR_GAUNT_CPP_US.get(n)
            if sph and d["shfft"]:
                d["vs_shfft"] = d["shfft"] / sph
                d["vs_gcpp"] = d["gcpp"] / sph
            if d["sph_cpu"] and d["shfft"]:
                d["vs_shfft_cpu"] = d["shfft"] / d["sph_cpu"]
        out.append(d)
    return out


def measured_crossover(rows):
    """The largest n up to which the Gaunt triple product integral (TPI) beat SphGrid
    at every measured order (None without both methods' TPI rows)."""
    t = {(r["n"], r["method"]): r["us_per_product_core"] for r in rows if r["task"] == "TPI"}
    ns = sorted({n for n, m in t if m == "sphgrid" and (n, "gaunt") in t})
    best = 0
    for n in ns:
        if t[(n, "gaunt")] < t[(n, "sphgrid")]:
            best = n
        else:
            break
    return best if ns else None


def _sum_cols(rows):
    if not any(r["method"] == "gaunt_unrolled" for r in rows):
        return SUM_COLS
    cols = list(SUM_COLS)
    i = [c[0] for c in cols].index("recursive")
    cols.insert(i, ("gaunt_unrolled", "Gaunt-unrolled us*core", "{:.4g}"))
    j = [c[0] for c in cols].index("vs_rec")
    cols.insert(j, ("vs_gu", "Sph vs Gaunt-unrolled", "{:.3g}x"))
    return cols


def report(header, rows, out_dir, plot=True, file=None):
    file = file or sys.stdout
    p = lambda *a: print(*a, file=file)  # noqa: E731
    p(f"# mi_shprod products benchmark: CPU {header['cpu']} ({header['cores']} cores), "
      f"threads={header['threads']}, lanes={header['lanes']}")
    p(f"# drjit {header['drjit']}, mitsuba {header['mitsuba']}, numpy {header['numpy']}, BLAS {header['blas']}")
    p(f"# {header['thread_note']}; kernel cache: {header['kernel_cache']}")
    p(f"# float32 sgemm {header['sgemm_size']}^3 ({header['threads']} thr, wall): {header['sgemm_start']:.1f} GFLOP/s at start, "
      f"{header['sgemm_end']:.1f} at end (ceiling = max); 1-thread sgemm per CPU-second: "
      f"{header['sgemm_core_start']:.1f} / {header['sgemm_core_end']:.1f} (per-core ceiling = max)")
    p(f"# load average start {header['load_start']}, end {header['load_end']} "
      f"(other jobs share the {header['cores']} cores); elapsed {header['elapsed_s']:.0f} s")
    p("# first[s]: first call at first_lanes lanes on a fresh kernel (trace+compile+small run); "
      "compile[s] = first - second call; steady: min of repeats, us/prod*core = time*threads/lanes; "
      "cpu = process CPU time / (wall*threads) of that call")
    common.print_table(rows, MAIN_COLS, file=file)
    notes = [f"  {r['task']} n={r['n']} {r['method']}: {r['note']}" for r in rows if r.get("note")]
    if notes:
        p("# notes:")
        for s in notes:
            p(s)
    chk = [(r["task"], r["n"], r["flops_per_product"], r["flops_ir"]) for r in rows
           if r["method"] == "sphgrid" and r.get("flops_ir")]
    if chk:
        p("# SphGrid flops/product, counted in the kernel's LLVM IR: row loop x trips / with the ops "
          "outside the loop: " + ", ".join(f"{t} n={n}: {a}/{b}" for t, n, a, b in chk))
    p("")
    p("# summary: us per product per core (wall time*threads/lanes) and speedups measured in this run; "
      "SHFFT / Gaunt C++ anchors: the peers' single-core numbers for the truncated triple product; "
      "(cpu) columns use process CPU time per product instead (robust when other jobs share the cores)")
    common.print_table(summary_rows(rows), _sum_cols(rows), file=file)
    cross = measured_crossover(rows)
    if cross is not None:
        from ..crossover import GAUNT_MAX_ORDER
        p(f"# method='auto' crossover (TPI): Gaunt faster than SphGrid up to n = {cross} in this run; "
          f"the table in mi_shprod/crossover.py says {GAUNT_MAX_ORDER['llvm']} (LLVM)")
    os.makedirs(out_dir, exist_ok=True)
    csv_path = os.path.join(out_dir, "products.csv")
    common.write_csv(csv_path, rows, FIELDS)
    p(f"# wrote {csv_path}")
    if plot:
        png = os.path.join(out_dir, "products.png")
        plot_rows(header, rows, png)
        p(f"# wrote {png}")


def plot_rows(header, rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    tasks = [t for t in ("TP", "TPI") if any(r["task"] == t for r in rows)]
    metrics = [("us_per_product_core", "µs per product × threads\n(wall clock, per core)"),
               ("cpu_us_per_product", "CPU µs per product\n(process CPU time, all threads)")]
    fig, axes = plt.subplots(len(metrics), len(tasks), figsize=(6.2 * len(tasks), 4.2 * len(metrics)),
                             squeeze=False, sharex=True)
    style = dict(sphgrid=("tab:red", "o", "SphGrid (Dr.Jit)"), gaunt=("tab:orange", "s", "Gaunt (Dr.Jit)"),
                 gaunt_unrolled=("tab:olive", "v", "Gaunt unrolled (Dr.Jit)"),
                 recursive=("tab:green", "^", "recursive (Dr.Jit)"), numpy=("tab:purple", "D", "SphGrid numpy/BLAS"))
    titles = dict(TP="truncated triple product (k=2, p=n)", TPI="triple product integral (k=3, p=1)")
    for i, (key, ylabel) in enumerate(metrics):
        for ax, task in zip(axes[i], tasks):
            for m, (col, mk, lab) in style.items():
                rr = sorted((r for r in rows if r["task"] == task and r["method"] == m and r.get(key)),
                            key=lambda r: r["n"])
                if rr:
                    ax.plot([r["n"] for r in rr], [r[key] for r in rr], marker=mk, color=col, label=lab)
                    red = [r for r in rr if r["lanes"] < header["lanes"]]
                    if red:
                        ax.plot([r["n"] for r in red], [r[key] for r in red], ls="none", marker=mk,
                                mfc="white", color=col)
                    for r in rr:
                        if r.get("kernel") == "loop" and m == "gaunt":
                            ax.annotate("loop kernel", (r["n"], r[key]), textcoords="offset points",
                                        xytext=(-62, -4), fontsize=7, color=col)
            if task == "TP":
                ns = sorted(ANCHOR_SHFFT_US)
                ax.plot(ns, [ANCHOR_SHFFT_US[n] for n in ns], "--", color="tab:blue", marker="x",
                        label="SHFFT C++ (peer, 1 core)")
                ax.plot(ns, [ANCHOR_GAUNT_CPP_US[n] for n in ns], "--", color="tab:brown", marker="x",
                        label="Gaunt C++ (peer, 1 core)")
            ax.set_yscale("log")
            ax.set_ylabel(ylabel)
            if i == 0:
                ax.set_title(titles[task])
            if i == len(metrics) - 1:
                ax.set_xlabel("SH order n")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(f"{header['cpu']}, {header['threads']} thread(s), {header['lanes']} lanes, float32 "
                 f"(hollow markers: fewer lanes); load avg at start {header.get('load_start', '?')}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
