"""Figures of ``bench render``: the speed/accuracy scatter with its Pareto front
(:func:`plot_pareto`) and time vs order per method (:func:`plot_times`), drawn from
the sweep's rows (the dicts of :func:`mi_shprod.bench.render_sweep.run_scene`, or
the rows of ``render.csv``) and the run's header dict."""
from __future__ import annotations

import math


STYLE = {  # (family, method, exact?) -> colour, marker, label
    "auto": ("tab:red", "*", "auto (tolerance)"),
    "mixed": ("tab:purple", "P", "mixed orders"),
    "sphgrid": ("tab:blue", "o", "sphgrid exact"),
    "sphgrid_t": ("tab:cyan", "v", "sphgrid approx. t"),
    "gaunt": ("tab:orange", "s", "gaunt"),
    "recursive": ("tab:green", "D", "recursive"),
}


def _style_key(r):
    if r["family"] in ("auto", "mixed"):
        return r["family"]
    if r["method"] == "sphgrid":
        return "sphgrid" if str(r["grid_t"]) == "exact" else "sphgrid_t"
    return r["method"]


def plot_pareto(header, rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    stems = [s for s in header["scene_list"] if any(r["scene"] == s and r.get("status") == "ok" for r in rows)]
    if not stems:
        return
    nc = min(2, len(stems))
    nr = math.ceil(len(stems) / nc)
    fig, axes = plt.subplots(nr, nc, figsize=(6.4 * nc, 4.6 * nr), squeeze=False)
    for ax, stem in zip(axes.flat, stems):
        rr = [r for r in rows if r["scene"] == stem and r.get("status") == "ok"]
        seen = set()
        for r in rr:
            k = _style_key(r)
            col, mk, lab = STYLE[k]
            ax.scatter(r["shading_s"], r["rel_mse"], color=col, marker=mk, s=60 if k == "auto" else 34,
                       label=None if k in seen else lab, zorder=3, edgecolors="k", linewidths=0.3)
            seen.add(k)
            tag = (f"{r['order']}" if r["family"] == "uniform" else
                   f"{r['tolerance']:g}" if r["family"] == "auto" else "")
            if r["family"] == "uniform" and k == "sphgrid_t":
                tag += f",t{r['grid_t']}"
            if tag:
                ax.annotate(tag, (r["shading_s"], r["rel_mse"]), fontsize=6, xytext=(3, 2),
                            textcoords="offset points")
        fr = sorted((r for r in rr if r.get("pareto")), key=lambda r: r["shading_s"])
        if fr:
            xs, ys = [], []
            for r in fr:
                if xs:
                    xs.append(r["shading_s"])
                    ys.append(ys[-1])
                xs.append(r["shading_s"])
                ys.append(r["rel_mse"])
            ax.plot(xs, ys, "-", color="k", lw=1.0, alpha=0.7, label="Pareto front", zorder=2)
        noise = rr[0].get("ref_noise_rel_mse")
        if noise:
            ax.axhline(noise, ls="--", color="gray", lw=0.8, label="reference noise")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("steady shading time per frame [s]")
        ax.set_ylabel("relative MSE vs path (max_depth=2)")
        ax.set_title(f"{stem} ({rr[0]['width']}x{rr[0]['height']}, {rr[0]['spp']} spp)", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    for ax in list(axes.flat)[len(stems):]:
        ax.axis("off")
    fig.suptitle(f"shprt speed vs accuracy; labels: n (uniform), tol (auto); {header['cpu']}, "
                 f"{header['threads']} threads on {header['cores']} shared cores", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_times(header, rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    uni = [r for r in rows if r["family"] == "uniform" and r.get("status") == "ok"]
    if not uni:
        return
    stems = [s for s in header["scene_list"] if any(r["scene"] == s for r in uni)]
    lstyles = ["-", "--", ":", "-."]
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(16, 4.6))
    for si, stem in enumerate(stems):
        ls = lstyles[si % len(lstyles)]
        for k in ("sphgrid", "sphgrid_t", "gaunt", "recursive"):
            rr = sorted((r for r in uni if r["scene"] == stem and _style_key(r) == k), key=lambda r: r["order"])
            if k == "sphgrid_t":  # the smallest t of each order
                best = {}
                for r in rr:
                    if r["order"] not in best or int(r["grid_t"]) < int(best[r["order"]]["grid_t"]):
                        best[r["order"]] = r
                rr = [best[n] for n in sorted(best)]
            if not rr:
                continue
            col, mk, lab = STYLE[k]
            a1.plot([r["order"] for r in rr], [r["shading_s"] for r in rr], ls, marker=mk, color=col)
            a2.plot([r["order"] for r in rr], [r["first_render_s"] for r in rr], ls, marker=mk, color=col)
        rr = sorted((r for r in uni if r["scene"] == stem and _style_key(r) == "sphgrid"), key=lambda r: r["order"])
        a3.plot([r["order"] for r in rr], [r["precompute_cold_s"] for r in rr], ls, marker="o", color="k",
                label=stem)
    a1.set_title("steady shading time per frame", fontsize=10)
    a2.set_title("first shading pass (trace + compile)", fontsize=10)
    a3.set_title("precompute (cold: lighting, BRDF, visibility)", fontsize=10)
    for a in (a1, a2, a3):
        a.set_xlabel("uniform SH order n (n_L = n_V = n_rho)")
        a.set_ylabel("seconds")
        a.set_yscale("log")
        a.grid(True, which="both", alpha=0.3)
    from matplotlib.lines import Line2D
    meth = [Line2D([], [], color=STYLE[k][0], marker=STYLE[k][1], ls="-", label=STYLE[k][2])
            for k in ("sphgrid", "sphgrid_t", "gaunt", "recursive")]
    scn = [Line2D([], [], color="k", ls=lstyles[i % len(lstyles)], label=st) for i, st in enumerate(stems)]
    a1.legend(handles=meth + scn, fontsize=7)
    a3.legend(fontsize=7)
    fig.suptitle(f"colour/marker = method, line style = scene; sphgrid approx. t: the smallest t of the "
                 f"sweep; {header['res']} px, {header['spp']} spp; "
                 f"{header['cores']} shared cores", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
