"""Native DAQP kernels (qp/_native.py) against the NumPy/LAPACK path and the references."""

import ctypes
import warnings

import numpy as np
import pytest
from scipy.linalg import lapack

from platoonmpc import codegen
from platoonmpc.qp import QpStatus, make_solver
from platoonmpc.qp import _native
from platoonmpc.qp.condensed import condense

from test_backends import random_qp
from test_condensed_backends import OPTS, assert_same, recorded

pytestmark = pytest.mark.skipif(_native.load() is None, reason="no C compiler on this machine")


@pytest.fixture(scope="module")
def qps_and_refs():
    qps = recorded()
    return qps, [make_solver("clarabel", q.dims, tol=1e-10).solve(q) for q in qps]


def solver(dims, native, **kw):
    s = make_solver("daqp", dims, native=native, **{**OPTS["daqp"], **kw})
    return s


def test_factor_is_lapacks_and_the_linear_term_its_solve(qps_and_refs):
    for qp in qps_and_refs[0]:
        s = solver(qp.dims, True)
        c = condense(qp)
        s._buffers(c)
        assert s._ws.factor()
        L = np.tril(s._ws.C)
        ref = np.tril(lapack.dpotrf(c.H, lower=1)[0])
        np.testing.assert_allclose(L, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
        np.testing.assert_allclose(L @ s._ws.fz, c.f, rtol=1e-10, atol=1e-10)
        np.testing.assert_array_equal(s._ws.bt, c.bounds + s._tol)


def test_factor_reports_an_indefinite_hessian():
    qp = random_qp(0)
    s = solver(qp.dims, True)
    c = condense(qp)
    c.H[:] = -np.eye(c.n)
    s._buffers(c)
    assert not s._ws.factor()
    sol = s.solve_condensed(c)
    assert sol.status == QpStatus.FAILED


def test_free_is_the_unconstrained_minimiser_and_its_row_check():
    qp = random_qp(1)
    s = solver(qp.dims, True)
    c = condense(qp)
    s._buffers(c)
    assert s._ws.factor()
    nv = s._ws.free()
    w = -np.linalg.solve(c.H, c.f)
    np.testing.assert_allclose(s._ws.w, w, rtol=1e-9, atol=1e-9)
    s._C = s._ws.C
    np.testing.assert_array_equal(s._ws.viol[:nv], s._violated(c, s._ws.w.copy()))


@pytest.mark.parametrize("native", [True, False])
def test_recorded_sequence_native_and_numpy_agree(qps_and_refs, native):
    """Warm-started along the recorded sequence (guesses, DAQP rounds, unconstrained
    steps): both implementations return the reference solutions."""
    qps, refs = qps_and_refs
    s = solver(qps[0].dims, native)
    assert (s.native and _native.load() is not None) == native
    for qp, ref in zip(qps, refs):
        s.advance()
        a = s.solve(qp)
        b = s.solve(qp)  # the same step again: the unmoved guess
        for sol in (a, b):
            assert sol.status == QpStatus.SOLVED
            assert_same(sol, ref)
    assert (s._ws is not None) == native


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("infeasible", [False, True])
def test_random_qps_native_guess_matches_clarabel(seed, infeasible):
    qp = random_qp(seed, infeasible=infeasible)
    ref = make_solver("clarabel", qp.dims, tol=1e-10).solve(qp)
    s = solver(qp.dims, True)
    s.advance()
    first = s.solve(qp)
    again = s.solve(qp)
    for sol in (first, again):
        assert sol.status == QpStatus.SOLVED
        assert_same(sol, ref)


def test_guess_accepts_the_solution_and_corrects_wrong_guesses(qps_and_refs):
    """The kernel accepts the solution's own active set in one solve, rejects the other
    bounds, and recovers a left-out active row by a correction (not within one solve);
    the unconstrained minimiser violates rows of the active set."""
    for qp, ref in zip(*qps_and_refs):
        s = solver(qp.dims, True)
        s.solve(qp)
        P, lp = s._act.copy(), s._act_lam.copy()
        if P.size < 2:
            continue
        ws = s._ws
        assert ws.factor()
        found = ws.guess(P, lp, 1)
        assert found is not None
        w, P1, lam1, solves = found
        assert solves == 1
        np.testing.assert_array_equal(P1, P)
        np.testing.assert_allclose(lam1, lp, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(w.reshape(ref.u.shape), ref.u, atol=1e-5)
        found = ws.guess(P, -lp, 4)  # the other bounds: rejected, or corrected to the solution
        assert found is None or np.array_equal(found[1], P)
        assert ws.guess(P[1:], lp[1:], 1) is None
        found = ws.guess(P[1:], lp[1:], 4)
        if found is not None:  # corrected: the same solution
            np.testing.assert_array_equal(found[1], P)
            np.testing.assert_allclose(found[0].reshape(ref.u.shape), ref.u, atol=1e-5)
        nv = ws.free()
        assert nv > 0 and np.isin(ws.viol[:nv], P).any()


def test_guess_holds_soft_rows_with_slack(qps_and_refs):
    """Recorded QPs whose solution has slack: the native guess reproduces it (the soft rows
    held beyond their bounds), no DAQP call, the reference slacks."""
    seen = 0
    for qp, ref in zip(*qps_and_refs):
        if ref.slack.max() < 1e-3:
            continue
        s = solver(qp.dims, True)
        s.advance()
        s.solve(qp)
        again = s.solve(qp)
        assert again.info["rounds"] == 0 and again.info["guesses"] == 1
        assert_same(again, ref)
        seen += 1
    assert seen >= 1


def test_solution_arrays_are_not_overwritten_by_the_next_solve(qps_and_refs):
    qps, refs = qps_and_refs
    s = solver(qps[0].dims, True)
    sols = [s.solve(qp) for qp in qps]
    for sol, ref in zip(sols, refs):
        assert_same(sol, ref)


def test_compiled_c_is_cached_and_falls_back_without_a_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("PLATOONMPC_CACHE", str(tmp_path))
    src = "double twice(double x) { return 2.0 * x; }\n"
    lib = codegen.compiled_c("twice_test", src)
    lib.twice.argtypes, lib.twice.restype = [ctypes.c_double], ctypes.c_double
    assert lib.twice(1.5) == 3.0
    (so,) = (tmp_path / "codegen").glob("twice_test_*.so")
    stamp = so.stat().st_mtime_ns
    codegen.compiled_c("twice_test", src)
    assert so.stat().st_mtime_ns == stamp  # cache hit
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    monkeypatch.setattr(codegen, "_WARNED", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert codegen.compiled_c("other_test", src) is None
    assert any("no C compiler" in str(w.message) for w in caught)


def test_finish_gives_the_states_and_slacks_of_numpy(qps_and_refs):
    for qp in qps_and_refs[0]:
        s = solver(qp.dims, True)
        sol = s.solve(qp)
        c = s._cqp
        w = sol.u.ravel()
        np.testing.assert_allclose(sol.x, c.states(w), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sol.slack, c.slack(w), rtol=1e-12, atol=1e-12)
        assert np.all(sol.slack[:, ~qp.dims.soft] == 0.0)


def test_moved_active_set_is_the_nonzero_part_of_the_moved_multipliers(qps_and_refs):
    """The warm start's moved active set from the active rows alone equals flatnonzero and
    take of all rows' multipliers moved one stage on (signed zeros dropped as there)."""
    qps, _ = qps_and_refs
    s = solver(qps[0].dims, True)
    s.solve(qps[0])
    rng = np.random.default_rng(11)
    for _ in range(500):
        act = np.unique(rng.integers(0, s._nrow, rng.integers(0, 40)))
        lam = rng.normal(size=act.size)
        lam[rng.random(act.size) < 0.1] = -0.0
        s._act, s._act_lam = act, lam
        full = s._warm_lam(True)
        P = np.flatnonzero(full)
        got = s._moved_active_set()
        assert np.array_equal(got[0], P) and np.array_equal(got[1], full.take(P))


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("infeasible", [False, True])
def test_factor_free_is_factor_then_free_then_finish(seed, infeasible):
    """The fused call (a QP without an active row to guess) gives bit for bit what the three
    kernels give one after the other, and -1 on an indefinite Hessian."""
    qp = random_qp(seed, infeasible=infeasible)
    a, b = solver(qp.dims, True), solver(qp.dims, True)
    c = condense(qp)
    a._buffers(c)
    b._buffers(c)
    assert a._ws.factor()
    nv = a._ws.free()
    assert b._ws.factor_free() == nv
    for name in ("C", "fz", "bt", "w"):
        assert np.array_equal(getattr(a._ws, name), getattr(b._ws, name))
    assert np.array_equal(a._g, b._g) and np.array_equal(a._ws.viol[:nv], b._ws.viol[:nv])
    if nv == 0:
        x, slack = a._ws.finish()
        got = b._ws.solution()
        assert np.array_equal(x, got[0]) and np.array_equal(slack, got[1])
    c.H[:] = -np.eye(c.n)
    assert b._ws.factor_free() == -1


def test_a_step_without_active_rows_solves_in_one_native_call(qps_and_refs, monkeypatch):
    """Cold, or with nothing active last time, the back-end's numerical part is the fused
    call alone (no separate factor, free or finish), with the solution of the reference."""
    qps, refs = qps_and_refs
    s = solver(qps[0].dims, True)
    calls, free_steps = [], 0
    s.solve(qps[0])
    ws = s._ws
    for name in ("factor", "free", "finish", "guess"):
        orig = getattr(ws, name)
        monkeypatch.setattr(ws, name, lambda *a, _n=name, _f=orig: calls.append(_n) or _f(*a))
    for qp, ref in zip(qps, refs):
        s._act, s._act_lam = np.zeros(0, dtype=int), np.zeros(0)  # nothing active last time
        calls.clear()
        s.advance()
        sol = s.solve(qp)
        assert sol.status == QpStatus.SOLVED
        assert_same(sol, ref)
        if sol.info["rounds"] == 0:  # the unconstrained minimiser was the solution
            assert calls == [] and sol.info["guesses"] == 1
            free_steps += 1
    assert free_steps


_UNBLOCKED = r"""
#include <math.h>
#include <stdint.h>
/* the right-looking Cholesky one column at a time (pmpc_factor before its blocks) */
int64_t unblocked(int64_t n, double *C) {
    for (int64_t j = 0; j < n; ++j) {
        double *cj = C + j * n, d = cj[j];
        if (!(d > 0.0)) return j + 1;
        d = sqrt(d);
        cj[j] = d;
        for (int64_t i = j + 1; i < n; ++i) cj[i] /= d;
        for (int64_t k = j + 1; k < n; ++k) {
            double *ck = C + k * n, a = cj[k];
            for (int64_t i = k; i < n; ++i) ck[i] -= cj[i] * a;
        }
    }
    return 0;
}
"""


def test_blocked_factor_is_the_unblocked_one_bit_for_bit():
    """pmpc_factor's blocks of 4 columns give every entry the updates of the one-column
    order (same compiler and flags): the same factor, bit for bit, for sizes around the
    blocks, and the same failing pivot of an indefinite matrix."""
    ref = codegen.compiled_c("pmpc_test_unblocked_cholesky", _UNBLOCKED)
    ref.unblocked.argtypes, ref.unblocked.restype = [ctypes.c_int64, ctypes.c_void_p], ctypes.c_int64
    lib = _native.load()
    rng = np.random.default_rng(12)
    for trial in range(600):
        n = [60, 1, 2, 3, 4, 5, 7, 8, 9, 61, 63, 64][trial % 12]
        M = rng.normal(size=(n, n + 2))
        H = M @ M.T + rng.choice([1e-9, 1.0, 1e3]) * np.eye(n)
        if trial % 10 == 9:
            H[rng.integers(n), :] *= -1.0
            H = 0.5 * (H + H.T)
        got, f, fz = np.zeros((n, n), order="F"), rng.normal(size=n), np.zeros(n)
        zeros = np.zeros(2 * n)
        q = _native._Qp()
        q.n, q.m = n, 0
        for name, arr in (("H", H), ("C", got), ("f", f), ("fz", fz), ("b", zeros),
                          ("tol", zeros), ("bt", np.zeros(2 * n))):
            setattr(q, name, arr.ctypes.data)
        want = np.asfortranarray(H.copy())
        assert lib.pmpc_factor(ctypes.byref(q)) == ref.unblocked(n, want.ctypes.data)
        assert np.array_equal(np.tril(got), np.tril(want)) or not np.all(np.linalg.eigvalsh(H) > 0)
