"""The controller's glue kernels (mpc/_native.py: fill, shift) against their NumPy paths."""

import numpy as np
import pytest

from platoonmpc.mpc import Context, MpccController, default_config
from platoonmpc.mpc import _native
from platoonmpc.road.centerline import Centerline
from platoonmpc.vehicle import PAPER_CAR

pytestmark = pytest.mark.skipif(_native.glue() is None,
                                reason="no C compiler or Python headers on this machine")

CFG = default_config()
N = CFG.N
CURVE = Centerline(np.c_[np.linspace(0, 3000, 60), 40 * np.sin(np.linspace(0, 6, 60))],
                   left_width=1.8, right_width=1.8)


def without_glue(ctrl: MpccController) -> MpccController:
    ctrl._glue = ctrl.problem._glue = None
    return ctrl


def test_fill_is_numpys_assignments():
    """Random plans (also strided views, read-only arrays, NaN, signed zeros): the same
    stage parameters, every other entry left alone; and the same return value."""
    rng = np.random.default_rng(5)
    a, b = MpccController(PAPER_CAR, CFG).problem, without_glue(MpccController(PAPER_CAR, CFG)).problem
    assert a._glue is not None and b._glue is None
    for trial in range(100):
        big = rng.normal(size=(N + 1, 9))
        xbar = big[:, :7] if trial % 2 else np.ascontiguousarray(big[:, :7])
        ubar, u_prev = rng.normal(size=(N, 3)), rng.normal(size=3)
        xbar[rng.integers(N + 1), rng.integers(7)] = [np.nan, -0.0, np.inf][trial % 3]
        s = np.sort(rng.uniform(0, 2000, N + 1))
        frame = CURVE.frame(s) if trial % 3 else CURVE.frame(s)._replace(kappa=np.zeros(N + 1))
        s_ref, margin, s_max = (rng.normal(size=N + 1) for _ in range(3))
        if trial % 4 == 0:
            margin.setflags(write=False)
            s_max = np.full(N + 1, np.inf)[::-1]
        junk = rng.normal(size=a.P_rows.shape)
        a.P_rows[:], b.P_rows[:] = junk, junk
        ra = a.fill(xbar, ubar, u_prev, frame, s_ref, margin, s_max)
        rb = b.fill(xbar, ubar, u_prev, frame, s_ref, margin, s_max)
        assert np.array_equal(a.P_rows, b.P_rows, equal_nan=True)
        assert np.array_equal(np.signbit(a.P_rows), np.signbit(b.P_rows))
        assert np.array_equal(ra, rb, equal_nan=True)


def test_fill_takes_numpys_path_for_other_arguments():
    """A list, a scalar or integers: the kernel declines, NumPy converts (same result)."""
    a, b = MpccController(PAPER_CAR, CFG).problem, without_glue(MpccController(PAPER_CAR, CFG)).problem
    xbar, ubar, u_prev = np.ones((N + 1, 7)), np.ones((N, 3)), np.zeros(3)
    frame = CURVE.frame(np.linspace(0, 100, N + 1))
    for s_ref, margin in ((list(range(N + 1)), np.zeros(N + 1)), (np.arange(N + 1), 0.2)):
        for p in (a, b):
            p.fill(xbar, ubar, u_prev, frame, s_ref, margin, np.zeros(N + 1))
        assert np.array_equal(a.P_rows, b.P_rows)


@pytest.mark.parametrize("v", [3.0, 25.0])  # the low-speed model's code and eq. (1)'s
def test_steps_with_the_glue_are_those_without(v):
    """Closed-loop steps on a curve (shift, fill and the rest): bit for bit the same plan,
    also with a plan in another memory layout (a Fortran-ordered xbar: strided rows)."""
    a, b = MpccController(PAPER_CAR, CFG), without_glue(MpccController(PAPER_CAR, CFG))
    state = np.array([0.0, 0.3, 0.05, v, 0.0, 0.0])
    for k in range(8):
        ctx = Context(CURVE, v * CFG.Ts * (np.arange(N + 1) + k))
        ra, rb = a.step(state, 0.1 * k, ctx), b.step(state, 0.1 * k, ctx)
        for name in ("u", "x_pred", "u_pred", "slack"):
            assert np.array_equal(getattr(ra, name), getattr(rb, name)), name
        state = ra.x_pred[1, :6]
        if k == 4:
            a.xbar = np.asfortranarray(a.xbar)


def test_update_is_numpys_step_in_physical_units():
    """The SQP step (x · T_ξ added to the plan, two roundings): bit for bit, also with NaN,
    infinities and signed zeros, and a Fortran-ordered plan; other shapes take NumPy."""
    rng = np.random.default_rng(9)
    a, b = MpccController(PAPER_CAR, CFG), without_glue(MpccController(PAPER_CAR, CFG))
    for trial in range(200):
        xbar, ubar = rng.normal(size=(N + 1, 7)) * 30, rng.normal(size=(N, 3))
        x = rng.normal(size=(N + 1, 10)) * rng.choice([1e-8, 1.0, 1e8])
        x[rng.integers(N + 1), rng.integers(10)] = [np.nan, np.inf, -0.0, 0.0][trial % 4]
        if trial % 5 == 0:
            xbar = np.asfortranarray(xbar)
        got, want = a._update(xbar, ubar, x), b._update(xbar, ubar, x)
        for g, w in zip(got, want):
            assert np.array_equal(g, w, equal_nan=True)
            assert np.array_equal(np.signbit(g), np.signbit(w))
    got = a._update(np.zeros((N + 1, 7)), np.zeros((N, 3)), np.ones((N + 1, 10), dtype=np.float32))
    assert np.array_equal(got[0], np.tile(a.problem.T_xi[:7], (N + 1, 1)))
