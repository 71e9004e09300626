"""platoonmpc.interrupt: real SIGINTs to this process (main thread)."""

import os
import signal
import time

import pytest

from platoonmpc.interrupt import graceful_sigint, step_boundary


def _sigint():
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.01)  # the handler runs between bytecodes


def test_in_a_loop_the_first_ctrl_c_is_a_request_and_a_second_one_forces():
    before = signal.getsignal(signal.SIGINT)
    with graceful_sigint():
        with step_boundary() as stop:
            assert not stop()
            _sigint()
            assert stop()                      # requested, no exception
            with pytest.raises(KeyboardInterrupt):
                _sigint()                      # the user insists
        with pytest.raises(KeyboardInterrupt):
            _sigint()                          # outside a loop: at once
    assert signal.getsignal(signal.SIGINT) is before


def test_without_the_scope_nothing_changes():
    with step_boundary() as stop:
        assert not stop()
        with pytest.raises(KeyboardInterrupt):
            _sigint()


def test_a_ctrl_c_casadi_swallows_outside_a_loop_stops_the_next_loop(monkeypatch):
    """CasADi's SWIG layer calls an argument's ``shape`` while it picks an overload and
    clears what that raises: a Ctrl-C landing there (building a controller) was lost and
    ``bench`` ran to its end with exit 0. The next loop raises it before its first step;
    after that, loops run again."""
    import casadi as ca

    x = ca.MX.sym("x", 2)
    f = ca.Function("f", [x], [2 * x])
    shape, fired = ca.MX.shape, []

    def shape_with_a_ctrl_c(self):
        if not fired:
            fired.append(True)
            _sigint()  # the handler runs inside SWIG's type check
        return shape.fget(self)

    monkeypatch.setattr(ca.MX, "shape", property(shape_with_a_ctrl_c))
    with graceful_sigint():
        y = f(ca.MX.sym("y", 2))  # no exception reaches us: swallowed
        assert fired and y.shape == (2, 1)
        with pytest.raises(KeyboardInterrupt):
            with step_boundary():
                raise AssertionError("the loop must not start")
        with step_boundary() as stop:  # answered: the next loop runs
            assert not stop()
