"""Direct calls of generated C (codegen.direct_outputs, CompiledCall): the numbers of
CasADi's own compiled function, bit for bit, with outputs written in place."""

import casadi as ca
import numpy as np
import pytest

from platoonmpc import codegen

needs_cc = pytest.mark.skipif(codegen.find_compiler() is None, reason="no C compiler")


def _graph():
    """An MX graph of SX kernels like the condensing's: a kernel's output is an output and
    the next kernel's input, one value goes to two outputs, one is an inline product."""
    a, b = ca.SX.sym("a", 4), ca.SX.sym("b", 4)
    k1 = ca.Function("k1", [a, b], [a * b + ca.sin(a), ca.cos(b) - a[0] * b])
    k2 = ca.Function("k2", [a], [ca.exp(a[1:3]) * a[0]])
    X, Y = ca.MX.sym("X", 4, 3), ca.MX.sym("Y", 4)
    outs, u = [], Y
    for t in range(3):
        p, q = k1(X[:, t], u)
        outs += [p, k2(q)]
        u = p
    outs += [u * 2.0, k2(outs[0])]
    return ca.Function("cg_direct_test", [X, Y], outs + [outs[1]])


@needs_cc
def test_direct_outputs_remove_copies_and_keep_the_numbers(tmp_path, monkeypatch):
    monkeypatch.setenv("PLATOONMPC_CACHE", str(tmp_path))
    f = _graph()
    src = codegen.casadi_source(f)
    patched, removed = codegen.direct_outputs(src, f.name())
    assert removed > 0 and patched.count("casadi_copy(") < src.count("casadi_copy(")
    ref = codegen.compiled(f)
    call = codegen.compiled_call(f)
    rng = np.random.default_rng(3)
    for _ in range(5):
        X, Y = rng.normal(size=(3, 4)), rng.normal(size=4)  # column-major X (4 x 3)
        want = [np.asarray(v).ravel(order="F") for v in ref(X.T, Y)]
        outs = [np.full(f.nnz_out(i), np.nan) for i in range(f.n_out())]
        call.bind([X, Y], outs)()
        for w, o in zip(want, outs):
            assert w.tobytes() == o.tobytes()


@needs_cc
def test_compiled_call_checks_its_buffers(tmp_path, monkeypatch):
    monkeypatch.setenv("PLATOONMPC_CACHE", str(tmp_path))
    f = _graph()
    call = codegen.compiled_call(f)
    X, Y = np.zeros((3, 4)), np.zeros(4)
    outs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
    with pytest.raises(ValueError):
        call.bind([X], outs)
    with pytest.raises(ValueError):
        call.bind([X, Y], outs[:-1] + [np.zeros(f.nnz_out(f.n_out() - 1) + 1)])


def test_compiled_call_falls_back_to_none(monkeypatch):
    monkeypatch.setenv("PLATOONMPC_NO_CODEGEN", "1")
    monkeypatch.setattr(codegen, "_WARNED", True)
    assert codegen.compiled_call(_graph()) is None
