"""Ctrl-C as a request to stop a closed loop at the next step boundary.

A command-line run must stop within one control step on Ctrl-C and keep what it did; a
plain :class:`KeyboardInterrupt` cannot give that: raised in the middle of a step it
leaves the plants and the log half-updated, and raised inside an NLP solver (IPOPT
through CasADi) it is caught by the solver, which reports a failed step and carries on.

So the caller that owns the process (the CLI, or a user who asks for it) wraps its work in
:func:`graceful_sigint`. While a simulator loop runs inside :func:`step_boundary`, SIGINT
only sets a flag — solvers see no exception and finish the step — and the loop, which
checks the flag before each step, ends there and raises :class:`Interrupted` carrying
what was done. Outside a loop (building and compiling controllers, training a GP) SIGINT
raises :class:`KeyboardInterrupt` at once, as usual; so does a second Ctrl-C. Such an
exception can be swallowed on its way: CasADi's SWIG layer calls Python (an argument's
``shape``) while it picks an overload and clears any exception raised there, so a Ctrl-C
that lands while a controller's MX graph is built was lost (``bench`` then ran to its end
and exited 0). So a Ctrl-C raised outside a loop is also remembered, and the next loop
raises :class:`KeyboardInterrupt` before its first step if nothing has answered it by
then. Without :func:`graceful_sigint` nothing changes: the library installs no signal
handler of its own.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Any, Callable, Iterator

__all__ = ["Interrupted", "graceful_sigint", "step_boundary"]

EXIT_CODE = 130
"""Exit code of a command stopped by Ctrl-C (128 + SIGINT)."""


class Interrupted(KeyboardInterrupt):
    """A loop stopped on request (Ctrl-C) at a step boundary.

    Attributes
    ----------
    result : object or None
        What was done (the simulator's partial
        :class:`~platoonmpc.sim.simulator.SimResult`); None if no step was completed.
    """

    def __init__(self, result: Any = None):
        super().__init__("interrupted")
        self.result = result


class _Graceful:
    """The state of one :func:`graceful_sigint` scope (signals reach the main thread)."""

    def __init__(self) -> None:
        self.requested = False
        self.raised = False            # a KeyboardInterrupt raised outside a loop, unanswered
        self.loops = 0                 # simulator loops running (step_boundary depth)
        self._lock = threading.Lock()

    def handler(self, signum, frame) -> None:
        if self.loops > 0 and not self.requested:
            self.requested = True      # the loop stops before its next step
            return
        self.raised = True             # (if it is swallowed, the next loop raises it)
        raise KeyboardInterrupt


_ACTIVE: _Graceful | None = None  # signal dispositions are process-wide, and so is this


@contextmanager
def graceful_sigint() -> Iterator[None]:
    """Within this scope, Ctrl-C stops simulator loops at a step boundary.

    Installs a SIGINT handler (main thread only; elsewhere the scope does nothing) and
    restores the previous one on exit. A loop interrupted inside the scope raises
    :class:`Interrupted` with its partial result.
    """
    global _ACTIVE
    if threading.current_thread() is not threading.main_thread() or _ACTIVE is not None:
        yield
        return
    state = _Graceful()
    previous = signal.signal(signal.SIGINT, state.handler)
    _ACTIVE = state
    try:
        yield
    finally:
        _ACTIVE = None
        signal.signal(signal.SIGINT, previous)


@contextmanager
def step_boundary() -> Iterator[Callable[[], bool]]:
    """Mark a running closed loop; yields ``stop()``: whether a stop was requested.

    The loop calls ``stop()`` before each step and, when it returns True, ends and raises
    :class:`Interrupted` with what it did (a loop calls it once more after its last step,
    so a request made during that step is seen too). A request the loop never saw ends
    the scope with :class:`KeyboardInterrupt`; so does, at its entry, a Ctrl-C raised
    outside a loop that nothing answered (swallowed on its way, module docstring).
    Outside :func:`graceful_sigint`, ``stop()`` is always False.
    """
    state = _ACTIVE
    if state is None:
        yield _never
        return
    if state.raised:  # the KeyboardInterrupt of a Ctrl-C before this loop was swallowed
        state.raised = False
        raise KeyboardInterrupt
    heeded = False

    def stop() -> bool:
        nonlocal heeded
        if state.requested:
            heeded = True
        return heeded

    with state._lock:
        state.loops += 1
    try:
        yield stop  # (an exception of the loop's propagates from here)
        # a request that came after the loop's last ``stop()`` (in its last step) and that
        # no other loop still running will see: stop here, as outside a loop, rather than
        # let the caller carry on to its next loop or to its end (exit 0 on a Ctrl-C)
        if state.requested and not heeded and state.loops == 1:
            state.requested = False  # answered by this KeyboardInterrupt
            raise KeyboardInterrupt
    finally:
        with state._lock:
            state.loops -= 1


def _never() -> bool:
    return False
