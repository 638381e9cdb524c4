r"""Derivatives of the per-point lobe projection with respect to the BSDF's parameters.

:func:`~.brdf.project_lobe` is one symbolic loop over the K rule nodes that
accumulates ρ_ci = Σ_k w_k f_c(ω_k) Y_i(ω_k) for the C·n² coefficients. Dr.Jit
differentiates such a loop in reverse mode only by unrolling it into its AD
graph (K iterations × C·n² accumulators per lane), whose size, compile and
traversal time grow with the order until a render at the default orders does
not finish. This custom op keeps all three passes one symbolic loop over the
nodes, each lane's state the size of the primal's:

* primal: :func:`~.brdf.project_lobe` itself (no AD in the loop);
* reverse: with the coefficients' adjoints ρ̄_ci (per lane),
  ∂loss/∂θ = Σ_k w_k Σ_c [Σ_i ρ̄_ci Y_i(ω_k)] ∂f_c(ω_k)/∂θ, so each node re-evaluates
  f with AD and hands ``dr.backward_from(Σ_c f_c ḡ_c)`` the detached weights
  ḡ_c = w_k Σ_i ρ̄_ci Y_i(ω_k) (the pattern of Mitsuba's ``prb``);
* forward: ρ̇_ci = Σ_k w_k ḟ_c(ω_k) Y_i(ω_k), ḟ from ``dr.forward_to`` per node.

The gradients reach the BSDF's parameters directly (the nested traversals
above); the op's inputs are those parameters only so that it is recorded in
the AD graph, and they get no gradient of their own through it. The rule and the
shading frame are constants (the BSDF's orders and grading κ are chosen on the
host), and ``si`` is taken as it is (detached): what varies is ``bsdf.eval``.
"""
from __future__ import annotations

from ...sh import eval_sh


def _rule(si, n, samples, kappa):
    """The projection's node arrays and per-lane frame (as :func:`~.brdf.project_lobe`)."""
    import mitsuba as mi
    import drjit as dr
    from ..common.device import aligned
    from .brdf import lobe_rule
    d, wt, _ = lobe_rule(n, kappa, samples)
    nodes = tuple(mi.Float(aligned(a)) for a in (d[:, 0], d[:, 1], d[:, 2], wt))
    r = mi.Vector3f(-si.wi.x, -si.wi.y, si.wi.z)      # mirror direction (shading frame)
    return nodes, int(d.shape[0]), mi.Frame3f(dr.normalize(r))


def _node(nodes, k, fr, si, n):
    """Node k's weight, local direction ``wo`` and world SH basis Y (n² Floats)."""
    import mitsuba as mi
    import drjit as dr
    tx, ty, tz, tw = nodes
    q = mi.Vector3f(dr.gather(mi.Float, tx, k), dr.gather(mi.Float, ty, k), dr.gather(mi.Float, tz, k))
    wo = fr.to_world(q)
    return dr.gather(mi.Float, tw, k), wo, eval_sh(n, si.to_world(wo))


def _make_op():
    import mitsuba as mi
    import drjit as dr

    class LobeProjection(dr.CustomOp):
        def eval(self, params, si, n, samples, kappa, bsdf):
            from .brdf import project_lobe
            self.si, self.n, self.samples, self.kappa, self.bsdf = si, n, samples, kappa, bsdf
            with dr.suspend_grad():
                return project_lobe(si, n, samples=samples, kappa=kappa, bsdf=bsdf)

        def _loop(self, body, state):
            si, n = self.si, self.n
            nodes, K, fr = _rule(si, n, self.samples, self.kappa)
            ctx = mi.BSDFContext()
            b = si.bsdf() if self.bsdf is None else self.bsdf

            def step(k, *acc):
                wk, wo, Y = _node(nodes, k, fr, si, n)
                with dr.resume_grad():
                    f = b.eval(ctx, si, wo)
                    out = body(f, wk, Y, acc)
                return (k + 1, *out)

            res = dr.while_loop(state=(mi.UInt32(0), *state), cond=lambda k, *a: k < K, body=step,
                                label="mi_shprod_brdf_projection_ad")
            return list(res[1:])

        def forward(self):
            n2 = self.n * self.n
            C = max(1, dr.size_v(mi.Spectrum))
            N = dr.width(self.si)

            def body(f, wk, Y, acc):
                df = dr.forward_to(f)
                out = list(acc)
                for c in range(C):
                    fc = dr.detach(df[c]) * wk
                    for i in range(n2):
                        out[c * n2 + i] = dr.fma(fc, Y[i], acc[c * n2 + i])
                return out

            flat = self._loop(body, [dr.zeros(mi.Float, N) for _ in range(C * n2)])
            dr.eval(flat)
            self.set_grad_out([flat[c * n2:(c + 1) * n2] for c in range(C)])

        def backward(self):
            n2 = self.n * self.n
            gy = self.grad_out()
            C = len(gy)

            def body(f, wk, Y, acc):
                s = None
                for c in range(C):
                    gc = gy[c][0] * Y[0]
                    for i in range(1, n2):
                        gc = dr.fma(gy[c][i], Y[i], gc)
                    term = f[c] * dr.detach(gc * wk)
                    s = term if s is None else s + term
                dr.backward_from(s)
                return list(acc)

            self._loop(body, [])
            dr.eval()

        def name(self):
            return "mi_shprod.lobe_projection"

    return LobeProjection


_OP = None


def project_lobe_ad(si, n: int, samples: float, kappa: float, params, bsdf=None):
    """:func:`~.brdf.project_lobe` (``bsdf``, or ``si.bsdf()`` per lane when None;
    the same result) whose derivatives reach the BSDF parameters ``params`` (the
    values with gradients enabled, e.g. a roughconductor's ``alpha``) in forward
    and reverse mode."""
    import drjit as dr
    global _OP
    if _OP is None:
        _OP = _make_op()
    if not params:
        raise ValueError("project_lobe_ad: 'params' is empty (no parameter has gradients enabled); "
                         "use project_lobe")
    return dr.custom(_OP, list(params), dr.detach(si), int(n), float(samples), float(kappa), bsdf)


_CHECKED = {}    # (BSDF class, parameter name) -> None (complete) or the mismatch in words


def derivative_check(bsdf, key: str, probes: int = 32, seed: int = 5):
    """None when ``bsdf.eval``'s AD derivative with respect to parameter ``key`` is
    that of finite differences, else the two values in words.

    shprt's BSDF gradients are exactly those of ``bsdf.eval``. A plugin can
    differentiate a parameter only in part (Mitsuba's ``roughplastic`` computes its
    transmittance tables from ``alpha`` without AD), which would make the render's
    gradient silently wrong. So, once per plugin class and parameter, the
    directional derivative along a uniform shift of the value (all of a colour's
    channels, every texel of a texture) is taken at random directions and surface
    points, by forward AD from a detached copy (no other parameter's gradient is
    touched) and by a central difference; the parameter is then restored to its
    own variable (the same JIT and AD indices), so the scene, its gradients and
    fingerprints are as they were. A
    difference that cannot be evaluated (a value at the edge of its domain) is
    not held against the parameter."""
    import math
    import numpy as np
    import mitsuba as mi
    import drjit as dr
    from .brdf import _canonical_si
    cache_key = (bsdf.class_name(), key)
    if cache_key in _CHECKED:
        return _CHECKED[cache_key]
    params = mi.traverse(bsdf)
    # params[key] aliases the BSDF's member (assigning to it overwrites it in place):
    # a second handle of the same variable restores it (made with AD on: mi.render's
    # primal pass suspends it, and a handle made then would be a detached one)
    with dr.resume_grad():
        orig = type(params[key])(params[key])
    rng = np.random.default_rng(seed)

    def hemi(k):
        z = rng.uniform(0.1, 1, k)
        p = rng.uniform(0, 2 * math.pi, k)
        s = np.sqrt(1 - z * z)
        return np.stack([s * np.cos(p), s * np.sin(p), z], -1)
    si = _canonical_si(hemi(probes), rng.uniform(0, 1, (probes, 2)))
    w = hemi(probes)
    wo = mi.Vector3f(w[:, 0], w[:, 1], w[:, 2])
    ctx = mi.BSDFContext()

    def total(value):
        params[key] = value
        params.update()
        f = bsdf.eval(ctx, si, wo)
        return dr.sum(sum(f[c] for c in range(dr.size_v(mi.Spectrum))) if dr.size_v(mi.Spectrum) > 1 else f)
    base = dr.detach(orig)
    scale = max(1.0, float(np.abs(np.asarray(base)).max()))
    h = 1e-3 * scale
    with dr.resume_grad():   # also for the restore: assigned with AD suspended, it would detach
        try:
            x = type(base)(base)
            dr.enable_grad(x)
            s = total(x)
            dr.forward_from(x)
            ad = float(np.asarray(dr.grad(s)).reshape(-1)[0])
            dr.disable_grad(x)
            fd = (float(np.asarray(dr.detach(total(base + h))).reshape(-1)[0])
                  - float(np.asarray(dr.detach(total(base - h))).reshape(-1)[0])) / (2 * h)
        finally:
            params[key] = orig
            params.update()
    out = None
    if math.isfinite(fd) and math.isfinite(ad) and abs(ad - fd) > 0.02 * max(abs(fd), abs(ad)) + 1e-4:
        out = (f"the directional derivative of {bsdf.class_name()}.eval along a uniform change of "
               f"'{key}' is {ad:.4g} by AD but {fd:.4g} by finite differences")
    _CHECKED[cache_key] = out
    return out
