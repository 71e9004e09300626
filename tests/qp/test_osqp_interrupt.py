"""OSQP consumes a Ctrl-C that arrives during its solve (its own interrupt listener): the
back-end finishes that QP and hands the signal on to the process's handler."""

import signal
from types import SimpleNamespace

import numpy as np
import osqp

from platoonmpc.qp.osqp_backend import OsqpSolver


class _Prob:
    """An OSQP problem whose first solve reports a Ctrl-C."""

    def __init__(self):
        self.calls = 0

    def update(self, **_):
        pass

    def solve(self, raise_error=False):
        self.calls += 1
        status = (osqp.SolverStatus.OSQP_SIGINT if self.calls == 1
                  else osqp.SolverStatus.OSQP_SOLVED)
        return SimpleNamespace(info=SimpleNamespace(status_val=status))


def test_a_ctrl_c_osqp_consumed_is_handed_on_after_the_qp_is_finished():
    solver = OsqpSolver.__new__(OsqpSolver)
    solver._prob = prob = _Prob()
    solver._q = solver._l = solver._u = np.zeros(1)
    seen = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    try:
        res = solver._run(np.zeros(1), np.zeros(1))
    finally:
        signal.signal(signal.SIGINT, old)
    assert prob.calls == 2 and res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
    assert seen == [signal.SIGINT]
