"""HPIPM back-end vs the independent Clarabel assembly, on random and recorded QPs."""

from pathlib import Path

import numpy as np
import pytest

from platoonmpc.errors import UnknownNameError
from platoonmpc.qp import OcpDims, OcpQp, QpStatus, make_solver

DATA = Path(__file__).parents[1] / "data" / "mpcc_qps.npz"


def random_qp(seed, N=6, nx=4, nu=2, ng=3, infeasible=False):
    rng = np.random.default_rng(seed)
    pat_C = rng.random((ng, nx)) < 0.6
    dims = OcpDims(N, nx, nu, ng, soft=np.array([True, False, True]), pattern={"C": pat_C})
    qp = OcpQp(dims)
    qp.A[:] = np.eye(nx) + 0.2 * rng.normal(size=qp.A.shape)
    qp.B[:] = rng.normal(size=qp.B.shape)
    qp.b[:] = 0.1 * rng.normal(size=qp.b.shape)
    M = rng.normal(size=(N + 1, nx, nx))
    qp.Q[:] = M @ M.transpose(0, 2, 1) + 0.1 * np.eye(nx)
    qp.R[:] = np.eye(nu)
    qp.S[:] = 0.1 * rng.normal(size=qp.S.shape)
    qp.q[:], qp.r[:] = rng.normal(size=qp.q.shape), rng.normal(size=qp.r.shape)
    qp.x0[:] = rng.normal(size=nx)
    qp.C[:] = rng.normal(size=qp.C.shape) * pat_C
    qp.D[:] = rng.normal(size=qp.D.shape)
    qp.lg[:], qp.ug[:] = -1.0, 1.0
    qp.lg[:, 1], qp.ug[:, 1] = -10.0, 10.0  # hard row, loose
    if infeasible:  # soft row 0 asks for g in [5, 5.1] at every stage, incl. x_0 fixed
        qp.lg[:, 0], qp.ug[:, 0] = 5.0, 5.1
    qp.lbu[:], qp.ubu[:] = -3.0, 3.0
    qp.lbx[:], qp.ubx[:] = -20.0, 20.0
    qp.rho1[:], qp.rho2[:] = 50.0, 2.0
    return qp


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("infeasible", [False, True])
def test_hpipm_matches_clarabel_on_random_qps(seed, infeasible):
    qp = random_qp(seed, infeasible=infeasible)
    a = make_solver("hpipm", qp.dims, tol=1e-9, max_iter=200).solve(qp)
    b = make_solver("clarabel", qp.dims, tol=1e-10).solve(qp)
    assert b.status == QpStatus.SOLVED
    assert a.status != QpStatus.FAILED
    np.testing.assert_allclose(a.x, b.x, atol=1e-5)
    np.testing.assert_allclose(a.u, b.u, atol=1e-5)
    np.testing.assert_allclose(a.slack, b.slack, atol=1e-5)
    if infeasible:  # the soft row cannot be met at the fixed x_0: slack is reported
        assert a.slack[0, 0] > 1e-3
    assert np.all(a.slack[:, 1] == 0)  # hard rows never report slack


def test_recorded_mpcc_qps_match_clarabel():
    data = np.load(DATA)
    n = int(data["count"])
    assert n >= 3
    slack_seen = False
    for i in range(n):
        qp = OcpQp.from_npz({k[len(f"{i}_"):]: data[k] for k in data.files if k.startswith(f"{i}_")})
        a = make_solver("hpipm", qp.dims, tol=1e-6, max_iter=50).solve(qp)
        b = make_solver("clarabel", qp.dims, tol=1e-10).solve(qp)
        assert a.status == QpStatus.SOLVED and b.status == QpStatus.SOLVED
        np.testing.assert_allclose(a.x, b.x, atol=1e-5)
        np.testing.assert_allclose(a.u, b.u, atol=1e-5)
        np.testing.assert_allclose(a.slack, b.slack, atol=1e-5)
        slack_seen |= a.slack.max() > 1e-3
    assert slack_seen  # the set contains QPs with active soft rows


def test_unknown_backend_is_named():
    with pytest.raises(UnknownNameError, match="nope"):
        make_solver("nope", random_qp(0).dims)
