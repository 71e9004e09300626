"""Test-session set-up shared by every test."""

import signal


def pytest_configure(config):
    """Tests of Ctrl-C send SIGINT to this process and expect Python's own handler. A
    process started in the background by a non-interactive shell (``cmd &``) inherits
    SIGINT *ignored*, and Python then leaves it ignored; give the session Python's
    default handler, as in a terminal."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
