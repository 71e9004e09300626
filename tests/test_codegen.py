"""Run-time code generation: same numbers as CasADi's interpreter, cached, fallback."""

import warnings

import casadi as ca
import numpy as np
import pytest

from platoonmpc import codegen


def _fn():
    x = ca.SX.sym("x", 3)
    return ca.Function("cg_test_fn", [x], [ca.sin(x) * ca.exp(x[0]), ca.jacobian(ca.sin(x), x)])


@pytest.mark.skipif(codegen.find_compiler() is None, reason="no C compiler on this machine")
def test_compiled_matches_interpreted_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("PLATOONMPC_CACHE", str(tmp_path))
    f = _fn()
    g = codegen.compiled(f)
    libs = list((tmp_path / "codegen").glob("*.so"))
    assert len(libs) == 1
    mtime = libs[0].stat().st_mtime_ns
    x = np.array([0.3, -1.2, 2.0])
    for a, b in zip(f(x), g(x)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-14)
    codegen.compiled(f)  # second build is a cache hit: the library is not rewritten
    assert libs[0].stat().st_mtime_ns == mtime


def test_fallback_without_compiler_warns_once(monkeypatch):
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    monkeypatch.setattr(codegen, "_WARNED", False)
    f = _fn()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        g1 = codegen.compiled(f)
        g2 = codegen.compiled(f)
    assert g1 is f and g2 is f
    msgs = [w for w in caught if "no C compiler" in str(w.message)]
    assert len(msgs) == 1
