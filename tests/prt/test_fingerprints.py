"""Fingerprints (``mi_shprod.prt.common.fingerprints``): what change detection
compares between frames."""
import numpy as np
import pytest

import mi_shprod  # noqa: F401

pytestmark = pytest.mark.usefixtures("mi_variant")


def test_a_fingerprint_keeps_the_variables_it_recorded_alive():
    """Setting a parameter rebinds the object mi.traverse hands out; the fingerprint
    holds its own handles, so the recorded variable indices stay allocated and no
    later array can take one of them and pass for the old value (the change would be
    missed)."""
    import drjit as dr
    import mitsuba as mi
    from mi_shprod.prt.common import fingerprints as FP
    em = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(np.random.default_rng(1).random((16, 32, 3))
                                                           .astype(np.float32))})
    params = mi.traverse(em)
    fp = FP.fingerprint(em)
    old = dict(fp.key[1])["data"][-1]                 # the data tensor's variable index

    def held():
        return {int(r.array.index) for r in fp._refs if dr.is_tensor_v(r)}
    assert old in held()
    for k in range(3):
        params["data"] = mi.TensorXf(np.full((16, 34, 3), 0.1 * (k + 1), np.float32))
        params.update()
        fresh = [mi.Float(np.full(600 + j, float(j), np.float32)) for j in range(64)]
        dr.eval(fresh)
        assert old not in {int(f.index) for f in fresh}
        assert old in held()                          # still ours, whatever rebinding happened
        assert FP.fingerprint(em).key != fp.key
