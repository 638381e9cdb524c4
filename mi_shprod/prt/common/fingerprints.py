r"""O(1) change detection for Mitsuba scene objects (what ``shprt`` must redo per frame).

A frame must notice every change a user makes the Mitsuba way
(``params = mi.traverse(scene); params[k] = v; params.update()``) without
hashing mesh buffers or envmap bitmaps, whose size is unbounded. Dr.Jit gives
every array a *variable index*; assigning a parameter installs a new variable
(a new index), and a scatter into an array also yields a new index. So the
fingerprint of an object is the tuple of (parameter name, the variable indices
of its value) over ``mi.traverse(obj)``, plus the object's identity: O(number of
parameters) per frame, independent of their sizes. Non-JIT values (Python
floats, strings) enter by value.

The fingerprint *keeps a reference* to every value it saw, so their variables
stay alive and an index can never be reused for a different array while the
fingerprint exists: equal fingerprints mean the very same variables, hence the
same contents. (A false "changed" — a new variable with equal contents — only
costs a recomputation; a false "unchanged" cannot happen.)

Which component depends on what (see :mod:`mi_shprod.prt.plan.changes`):

* lighting: the environment emitter's parameters (``data``, ``scale``,
  ``to_world``, ...);
* a shape's BRDF: the parameters of its BSDF (``alpha``, ``reflectance``, textures);
* visibility: the geometry of *every* shape (any occluder moving changes every
  shape's visibility), i.e. each shape's own parameters that are not those of a
  nested object (``vertex_positions``, ``faces``, ``vertex_normals``,
  ``to_world``, ...).
"""
from __future__ import annotations

# keys of nested objects in a shape's traversal (they are not its geometry)
NESTED = ("bsdf.", "emitter.", "interior_medium.", "exterior_medium.", "sensor.")


SMALL = 64   # arrays up to this width enter by value (see below)


def _leaf_ids(v) -> tuple:
    """Variable indices of a value's arrays; small arrays (scalars, colours,
    transforms) enter by value instead, because Mitsuba turns literal parameters
    into opaque variables (a new index, same value) the first time it renders."""
    import drjit as dr
    import numpy as np
    if dr.is_tensor_v(v):
        return ("T", tuple(v.shape)) + _leaf_ids(v.array)
    if dr.is_array_v(v):
        if dr.depth_v(v) == 1:
            if dr.width(v) <= SMALL:
                return ("v",) + tuple(np.asarray(dr.detach(v)).reshape(-1).tolist())
            return (int(v.index),)
        out = ()
        for e in v:
            out += _leaf_ids(e)
        return out
    if hasattr(v, "matrix"):           # Transform4f / AffineTransform4f
        return _leaf_ids(v.matrix)
    return (repr(v),)


class Fingerprint:
    """Identity of an object's current parameters (compare with ``==``)."""

    __slots__ = ("key", "_refs", "grad_params")

    def __init__(self, key, refs, grad_params):
        self.key = key
        self._refs = refs               # keeps the variables alive (see module doc)
        self.grad_params = grad_params  # names of parameters with gradients enabled

    def __eq__(self, other):
        return isinstance(other, Fingerprint) and self.key == other.key

    def __hash__(self):
        return hash(self.key)

    def changed(self, other) -> set:
        """Names of the parameters that differ between two fingerprints of one object
        (everything, marked ``"<object>"``, when they are not of the same object)."""
        if self.key[0] != other.key[0]:
            return {"<object>"}
        a, b = dict(self.key[1]), dict(other.key[1])
        return {k for k in set(a) | set(b) if a.get(k) != b.get(k)}

    def __repr__(self):
        return f"Fingerprint({len(self._refs)} parameters)"


def grad_enabled(v) -> bool:
    """Whether any Dr.Jit array inside a parameter value has gradients enabled.

    ``mi.traverse`` yields flat arrays (Float, Color3f), tensors (an envmap's or a
    bitmap texture's ``data``) and *structures* of arrays: a ``Transform4f``
    (``to_world``) is no Dr.Jit array type (``dr.is_diff_v`` is False for it) but
    holds its values in ``.matrix`` / ``.inverse_transpose``. ``dr.grad_enabled``
    walks such structures (``DRJIT_STRUCT``, tuples, lists, dicts), so it is asked
    of every value; non-Dr.Jit values (Python numbers, strings, scalar
    transforms) have no gradients. Evaluated under ``dr.resume_grad`` because
    ``mi.render`` runs its primal pass under ``dr.suspend_grad()``."""
    import drjit as dr
    if v is None or isinstance(v, (bool, int, float, str)):
        return False
    with dr.resume_grad():
        try:
            if dr.grad_enabled(v):
                return True
        except TypeError:
            pass
        m = getattr(v, "matrix", None)   # a transform type that is no Dr.Jit structure
        return m is not None and m is not v and grad_enabled(m)


def _hold(v):
    """A handle of our own on a parameter's value: Dr.Jit arrays (and a transform's
    matrix) get a new Python object on the same variables. ``mi.traverse`` hands
    out the object it keeps, and setting the parameter rebinds *that object* to
    the new variables, which would free the old ones: a later variable could then
    reuse a freed index and look unchanged to :func:`_leaf_ids`. Our own handle
    keeps the indices a fingerprint recorded allocated while it lives."""
    import drjit as dr
    if dr.is_array_v(v):
        return type(v)(v)
    m = getattr(v, "matrix", None)
    if m is not None and dr.is_array_v(m):
        return type(m)(m)
    return v


def fingerprint(obj, exclude_nested: bool = False) -> Fingerprint:
    """Fingerprint of a Mitsuba object (``None`` -> an empty one).

    ``exclude_nested``: leave out the parameters of nested objects (a shape's BSDF,
    area emitter, media): the shape's own geometry only.
    """
    import mitsuba as mi
    if obj is None:
        return Fingerprint(("none",), (), ())
    params = mi.traverse(obj)
    items, refs, grads = [], [obj], []   # obj kept alive: its id() stays unique
    for k in sorted(params.keys()):
        if exclude_nested and k.startswith(NESTED):
            continue
        v = params[k]
        refs.append(_hold(v))
        items.append((k, _leaf_ids(v)))
        if grad_enabled(v):
            grads.append(k)
    ptr = mi.ShapePtr(obj) if isinstance(obj, mi.Shape) else None
    ident = (obj.class_name(), id(obj)) if ptr is None else (obj.class_name(), id(obj), shape_ptr_id(ptr))
    return Fingerprint((ident, tuple(items)), tuple(refs), tuple(grads))


def shape_ptr_id(ptr) -> int:
    """The registry id of a ``mi.ShapePtr`` (distinguishes shapes that reuse an address)."""
    import numpy as np
    import drjit as dr
    import mitsuba as mi
    return int(np.asarray(dr.reinterpret_array(mi.UInt32, ptr)).reshape(-1)[0])
