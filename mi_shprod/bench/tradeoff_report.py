"""Tables and figures of ``bench tradeoff``: the t-sweep tables (uniform inputs and
the rendering-like families), the float32 round-off at t*, the multiple-product
tables (:func:`report`) and ``tradeoff.png`` / ``tradeoff_multi.png`` (:func:`plot`),
from the rows of :mod:`mi_shprod.bench.tradeoff`."""
from __future__ import annotations

from . import common


def _has_recursive(rs):
    """Whether a task's rows include the recursive approximation."""
    return any(r["method"] == "recursive" for r in rs)


def _t3n2(rs):
    """The paper's approximate grid t = 3n - 2 of a task's rows (n: the largest input order)."""
    return 3 * max(int(x) for x in str(rs[0]["orders"]).split("x")) - 2


SWEEP_COLS = [("task", "task", None), ("family", "inputs", None), ("t", "t", None), ("grid", "grid", None),
              ("ex", "exact", None), ("err64_mean", "err64 mean", "{:.2e}"), ("err64_max", "err64 max", "{:.2e}"),
              ("err64_agg", "err64 agg", "{:.2e}"), ("err32_mean", "err32 mean", "{:.2e}"),
              ("err32_max", "err32 max", "{:.2e}"), ("us_per_product", "us/product", "{:.3g}")]
FAM_COLS = [("task", "task", None), ("t", "t", None), ("ex", "exact", None)]
MULTI_COLS = [("family", "inputs", None), ("k", "k", None), ("p", "p", None), ("method", "method", None),
              ("t", "t", None), ("err64_mean", "err64 mean", "{:.2e}"), ("err64_max", "err64 max", "{:.2e}"),
              ("err64_agg", "err64 agg", "{:.2e}"), ("err32_mean", "err32 mean", "{:.2e}"),
              ("err32_agg", "err32 agg", "{:.2e}"), ("us_per_product", "us/product", "{:.3g}"),
              ("note", "note", None)]


def _disp(r):
    d = dict(r)
    d["grid"] = f"{r['n_theta']}x{r['n_phi']}" if r.get("n_theta") else "-"
    d["ex"] = ("yes" if r.get("exact") else "no") if r.get("t") is not None else "-"
    if r.get("method") == "recursive":
        d["t"] = "recursive"
    return d


def report(header, rows, mrows, families, file):
    p = lambda *a: print(*a, file=file)  # noqa: E731
    for line in header:
        p(line)
    p("")
    p("# Part 1 (paper Fig. 5): uniform inputs in [-1,1]; err = relative L2 error of the output coefficients "
      "vs the exact float64 product (err64: float64 at this t = approximation error alone; err32: Dr.Jit "
      "float32 kernel); us/product: Dr.Jit LLVM float32, steady state, all threads")
    for key in dict.fromkeys(r["task"] for r in rows):
        rs = [r for r in rows if r["task"] == key and r["family"] == "uniform"]
        rs = sorted(rs, key=lambda r: (r["method"] != "recursive", r.get("t") or 0))
        t0 = rs[0]
        p(f"\n## {t0['label']}: exact from t = {t0['t_exact']}"
          + (f"; t = 3n-2 = {_t3n2(rs)}" if _has_recursive(rs) else "")
          + f"; {t0['sets']} sets")
        common.print_table([_disp(r) for r in rs], SWEEP_COLS[1:], file=file)
    if families:
        p("\n# Part 1, rendering-like inputs: float64 error at t (the approximation error) as mean / max / agg, "
          "agg = sqrt(sum|g-ref|^2 / sum|ref|^2) over the sets; timings as above")
        for key in dict.fromkeys(r["task"] for r in rows):
            rs = [r for r in rows if r["task"] == key]
            t_ex = rs[0]["t_exact"]
            cols = list(FAM_COLS)
            table = {}
            for r in rs:
                tk = "recursive" if r["method"] == "recursive" else r["t"]
                d = table.setdefault(tk, dict(task=key, t=tk, ex=_disp(r)["ex"]))
                d[r["family"]] = "/".join(common.fmt(r[f"err64_{s}"], "{:.1e}") for s in ("mean", "max", "agg"))
            for f in ["uniform"] + list(families):
                cols.append((f, f, None))
            p(f"\n## {rs[0]['label']} (exact from t = {t_ex}; {rs[-1]['sets']} sets per family)")
            order = sorted(table, key=lambda t: -1 if t == "recursive" else t)
            common.print_table([table[t] for t in order], cols, file=file)
        p("\n# float32 kernel error at the exact t* (round-off only), per family: mean / max / agg")
        trs = []
        for key in dict.fromkeys(r["task"] for r in rows):
            rs = [r for r in rows if r["task"] == key and r["method"] == "sphgrid" and r["t"] == r["t_exact"]]
            d = dict(task=key, t=rs[0]["t"] if rs else None)
            for r in rs:
                d[r["family"]] = "/".join(common.fmt(r[f"err32_{s}"], "{:.1e}") for s in ("mean", "max", "agg"))
            trs.append(d)
        common.print_table(trs, [("task", "task", None), ("t", "t*", None)]
                           + [(f, f, None) for f in ["uniform"] + list(families)], file=file)
    if mrows:
        p("\n# Part 2: multiple products, n = %d, k inputs (lighting x (k-1) visibilities / uniform), p = 1 "
          "(the integral, compared as g_0) and p = n; exact SphGrid (t = bound), approximate (t = 3n-2), "
          "recursive (truncate to n after every Gaunt product)" % mrows[0]["n"])
        for fam in dict.fromkeys(r["family"] for r in mrows):
            rs = [r for r in mrows if r["family"] == fam]
            p(f"\n## {fam}: {rs[0]['sets']} sets, timings at {rs[0]['lanes']} lanes"
              + (f" (the kernels of '{rs[0]['timed_with']}', timed once: the values do not change them)"
                 if rs[0].get("timed_with") and rs[0]["timed_with"] != fam else ""))
            common.print_table(rs, MULTI_COLS[1:], file=file)


ERR_FLOOR = 1e-16


def _floor(e):
    """Errors for a log axis: exact zeros (and None) drawn at ERR_FLOOR."""
    return max(e or 0.0, ERR_FLOOR)


def plot(rows, mrows, families, header_line, png, png_multi):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = list(dict.fromkeys(r["task"] for r in rows))
    if keys:
        fig, axes = plt.subplots(2, len(keys), figsize=(4.2 * len(keys), 7.0), squeeze=False)
        colors = dict(zip(["uniform"] + list(families), plt.rcParams["axes.prop_cycle"].by_key()["color"]))
        for j, key in enumerate(keys):
            ax, axt = axes[0, j], axes[1, j]
            rs = [r for r in rows if r["task"] == key]
            t_ex = rs[0]["t_exact"]
            for f in ["uniform"] + list(families):
                fr = sorted([r for r in rs if r["family"] == f and r["method"] == "sphgrid"], key=lambda r: r["t"])
                if not fr:
                    continue
                t = [r["t"] for r in fr]
                lw = 2.0 if f == "uniform" else 1.2
                ax.semilogy(t, [_floor(r["err64_mean"]) for r in fr], "-o", ms=2.5, lw=lw,
                            color=colors[f], label=f"{f} mean")
                if f == "uniform":
                    ax.semilogy(t, [_floor(r["err64_max"]) for r in fr], "--", lw=1.0,
                                color=colors[f], label="uniform max")
                    ax.semilogy(t, [_floor(r["err32_mean"]) for r in fr], ":", lw=1.2,
                                color="gray", label="uniform mean, float32")
                    axt.plot(t, [r["us_per_product"] for r in fr], "-o", ms=2.5, color="C3", label="SphGrid (float32)")
                rec = [r for r in rs if r["family"] == f and r["method"] == "recursive"]
                if rec and f == "uniform":
                    ax.axhline(rec[0]["err64_mean"], color="C0", ls=":", lw=1.5, label="recursive (uniform mean)")
                    axt.axhline(rec[0]["us_per_product"], color="C0", ls=":", lw=1.5, label="recursive")
            for a in (ax, axt):
                a.axvline(t_ex, color="k", ls=":", lw=1.2, label=f"exact bound t={t_ex}")
                if _has_recursive(rs):
                    a.axvline(_t3n2(rs), color="C2", ls="-.", lw=1.0, label="t = 3n-2")
                a.grid(alpha=0.3)
                a.set_xlabel("t")
            ax.set_title(rs[0]["label"], fontsize=10)
            ax.set_ylabel(f"relative L2 error (float64; 0 drawn at {ERR_FLOOR:g})")
            axt.set_ylabel("µs / product (LLVM float32)")
            axt.set_ylim(bottom=0)
            ax.legend(fontsize=6, loc="lower left")
            axt.legend(fontsize=6, loc="upper left")
        fig.suptitle(header_line, fontsize=8)
        fig.tight_layout()
        fig.savefig(png, dpi=130)
        plt.close(fig)
    if mrows:
        fams = list(dict.fromkeys(r["family"] for r in mrows))
        fig, axes = plt.subplots(len(fams), 4, figsize=(16, 3.6 * len(fams)), squeeze=False)
        for i, fam in enumerate(fams):
            for j, (pp, what) in enumerate([(1, "err"), (1, "time"), ("n", "err"), ("n", "time")]):
                ax = axes[i, j]
                for m, c, ls in (("sphgrid exact", "C3", "-"), ("sphgrid t=3n-2", "C3", "--"), ("recursive", "C0", ":")):
                    rs = sorted([r for r in mrows if r["family"] == fam and r["method"] == m and
                                 (r["p"] == 1) == (pp == 1)], key=lambda r: r["k"])
                    if not rs:
                        continue
                    ks = [r["k"] for r in rs]
                    if what == "err":
                        ax.semilogy(ks, [_floor(r["err64_agg"]) for r in rs], ls, marker="o", ms=3,
                                    color=c, label=f"{m} agg")
                        ax.semilogy(ks, [_floor(r["err64_mean"]) for r in rs], ls, lw=0.7, alpha=0.5,
                                    color=c, label=f"{m} mean of per-set")
                        ax.semilogy(ks, [_floor(r["err32_agg"]) for r in rs], ls, lw=0.8,
                                    color="gray" if c == "C3" else "C9", label=f"{m} float32 agg")
                        ax.set_ylabel("rel. error (agg = sqrt(Σ|Δg|²/Σ|g|²))")
                    else:
                        ax.semilogy(ks, [r["us_per_product"] for r in rs], ls, marker="o", ms=3, color=c, label=m)
                        ax.set_ylabel("µs / product (LLVM float32)")
                ax.set_xlabel("k (inputs)")
                ax.set_title(f"{fam}: p = {'1' if pp == 1 else 'n'}", fontsize=9)
                ax.grid(alpha=0.3)
                ax.legend(fontsize=6)
        fig.suptitle(header_line, fontsize=8)
        fig.tight_layout()
        fig.savefig(png_multi, dpi=120)
        plt.close(fig)
