"""The controller's native reach check (mpc/_native.py) against its NumPy path, bit for bit."""

import numpy as np
import pytest

from platoonmpc.mpc import Context, MpccController, default_config
from platoonmpc.mpc import _native
from platoonmpc.road.centerline import Centerline
from platoonmpc.vehicle import PAPER_CAR

pytestmark = pytest.mark.skipif(_native.load() is None, reason="no C compiler on this machine")

CFG = default_config()
STRAIGHT = Centerline(np.c_[np.linspace(0, 3000, 60), np.zeros(60)], left_width=1.8, right_width=1.8)


def numpy_path(ctrl: MpccController) -> MpccController:
    """``ctrl`` with its reach check in NumPy (as without a compiler)."""
    ctrl._reach = None
    ctrl._rear_qp = None
    return ctrl


@pytest.mark.parametrize("seed", range(4))
def test_kernel_is_the_numpy_braking_steps_and_row_values(seed):
    """Random rows, plan steps and applied D (at, above and below the ramp's floor, NaN):
    the same D, ω_D, row values and hit as the NumPy path."""
    rng = np.random.default_rng(seed)
    ctrl = MpccController(PAPER_CAR, CFG)
    assert ctrl._reach is not None
    qp = ctrl.condenser.qp
    ub, A = ctrl._rear_rows(qp)
    ref = numpy_path(MpccController(PAPER_CAR, CFG))
    for trial in range(200):
        A[:] = rng.normal(size=A.shape) * (rng.random(A.shape) < 0.7)
        ub[:] = rng.normal(size=ub.shape) * rng.choice([0.1, 1.0, 10.0])
        if trial % 7 == 0:
            ub[rng.integers(0, ub.size)] = np.inf
        ctrl.problem.P_rows[:, 10] = rng.normal(size=CFG.N + 1) * 0.05
        ref.problem.P_rows[:] = ctrl.problem.P_rows
        d = rng.choice([rng.uniform(-1, 1), PAPER_CAR.D_min, 0.0, np.nan])
        ctrl.u_prev[0] = ref.u_prev[0] = d
        hit = ctrl._reach(ctrl.u_prev[0])
        wD = ref._braking_steps()
        reach = A[:, ::3] @ wD
        assert np.array_equal(ctrl._reach.wD, wD, equal_nan=True)
        assert np.array_equal(ctrl._reach.D[1:], ref._D[1:], equal_nan=True)
        assert np.array_equal(ctrl._reach.reach, reach, equal_nan=True)
        assert hit == bool((reach > ub).any())


def test_impossible_braking_steps_are_those_of_the_numpy_path():
    """A stopped car 15 m ahead at 25 m/s (the bounds are raised at every step): native and
    NumPy controllers give the same steps, bit for bit."""
    a, b = MpccController(PAPER_CAR, CFG), numpy_path(MpccController(PAPER_CAR, CFG))
    state = np.array([0.0, 0.05, 0.01, 25.0, 0.02, 0.02])
    ref = 25.0 * CFG.Ts * np.arange(CFG.N + 1)
    for ctrl in (a, b):
        ctrl.step(state, 0.0, Context(STRAIGHT, ref))
    front = np.full(CFG.N + 1, 15.0)
    for k in range(4):
        ctx = Context(STRAIGHT, ref, front_s=front, front_sigma=np.full(CFG.N + 1, 0.5))
        ra, rb = a.step(state, 0.1 * (k + 1), ctx), b.step(state, 0.1 * (k + 1), ctx)
        for name in ("u", "x_pred", "u_pred", "slack"):
            assert np.array_equal(getattr(ra, name), getattr(rb, name)), name
    assert a.counters["rear_within_reach"] == b.counters["rear_within_reach"] == 4


def test_bind_rejects_rows_of_another_shape():
    ctrl = MpccController(PAPER_CAR, CFG)
    with pytest.raises(ValueError, match="contiguous float64"):
        ctrl._reach.bind(np.zeros((CFG.N, 3 * CFG.N)), np.zeros(CFG.N + 1), 3)
