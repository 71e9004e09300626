"""Test-session set-up shared by every test."""

import fcntl
import os
import signal
import tempfile

import pytest

# ---------------------------------------------------------------- xdist scheduling
# pyproject's addopts run the suite on 2 processes (pytest-xdist, ``--dist loadgroup``).
# Every test module is one work unit (its module-scoped fixtures are made once, on one
# worker); modules whose tests share closed-loop runs (``simulate_once`` below) are one
# unit together. Units start heaviest first (longest processing time first), so that the
# two workers finish together instead of one waiting for a late minute-long test.
SHARED_UNITS = {
    "tests/sim/test_plf_scenarios.py": "bundled-plf-runs",
    "tests/mpc/test_gp_trust_loops.py": "bundled-plf-runs",
    "tests/sim/test_comm_scenarios.py": "bundled-plf-runs",
}
HEAVIEST_FIRST = (  # serial seconds on the 2-core machine, measured with --durations
    "tests/gp/test_defaults.py",            # 65: the shipped GP's full rebuild
    "bundled-plf-runs",                     # 110: 5-car bundled scenarios in closed loop
    "tests/test_cli_first_use.py",          # 65: command-line subprocesses
    "tests/report/test_report_cli.py",      # 62: report --quick
    "tests/campaign/test_campaign_run.py",  # 36: smoke campaign on a LocalCluster
    "tests/api/test_api.py",                # 35: README example, examples/quickstart.py
    "tests/net/test_lockstep.py",           # 24
    "tests/campaign/test_campaign_retry.py",  # 20
    "tests/mpc/test_gp_trust.py",           # 17
    "tests/viz/test_platoon_figures.py",    # 15
    "tests/mpc/test_nmpc.py",               # 15
)
# modules of ``alone`` tests (real-time deadlines, Ctrl-C answered within seconds): last,
# while the other worker has only short tests left to finish before they may start
ALONE_LAST = ("tests/net/test_faults.py",      # 28: 12 s real time over Zenoh
              "tests/test_cli_interrupt.py")  # 38: real SIGINTs to the command line


def pytest_configure(config):
    """Tests of Ctrl-C send SIGINT to this process and expect Python's own handler. A
    process started in the background by a non-interactive shell (``cmd &``) inherits
    SIGINT *ignored*, and Python then leaves it ignored; give the session Python's
    default handler, as in a terminal."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(config, items):
    """On pytest-xdist workers: each module (or shared unit) one ``xdist_group``, the
    heaviest first. A plain run (``-p no:xdist``, ``-n 0``) keeps pytest's own order."""
    if not hasattr(config, "workerinput"):
        return
    rank = {unit: i for i, unit in enumerate(HEAVIEST_FIRST)}
    rank.update({unit: 10_000 + i for i, unit in enumerate(ALONE_LAST)})

    def unit(item):
        path = item.nodeid.split("::", 1)[0]
        return SHARED_UNITS.get(path, path)

    for item in items:
        item.add_marker(pytest.mark.xdist_group(unit(item)))
    items.sort(key=lambda item: rank.get(unit(item), len(rank)))  # stable


def _flock(path, mode) -> int:
    """``path`` opened and locked (``fcntl.flock``); closing the descriptor unlocks it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, mode)
    return fd


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Under xdist a test marked ``alone`` (its assertions hold wall-clock deadlines: a
    real-time world, an answer to Ctrl-C within seconds) runs while no other worker runs
    a test, as in a one-process run: it takes the run's lock exclusively, every other
    test takes it shared (setup, call and teardown). A gate lock stops new shared holders
    while an ``alone`` test waits, so that it is not starved. The lock files live in the
    run's base temporary directory (the workers' basetemps are inside it)."""
    info = getattr(item.config, "workerinput", None)
    if info is None:
        yield
        return
    bt = item.config.option.basetemp
    root = os.path.dirname(os.path.abspath(bt)) if bt else tempfile.gettempdir()
    base = os.path.join(root, f"xdist-{info['testrunuid']}")
    alone = item.get_closest_marker("alone") is not None
    gate = _flock(base + ".gate", fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
    try:
        lock = _flock(base + ".lock", fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
    finally:
        if not alone:
            os.close(gate)
    try:
        yield
    finally:
        os.close(lock)
        if alone:
            os.close(gate)


# ---------------------------------------------------------------- shared closed loops
@pytest.fixture(scope="session")
def simulate_once():
    """``simulate(run, progress=False)``, run once per session and full configuration
    (keyed on ``run.model_dump_json()``: a run is deterministic in its configuration,
    which holds every seed). For tests that assert on the same bundled run; the
    result's log arrays are read-only, so that no test can change another's data."""
    from platoonmpc.sim.simulator import simulate

    cache = {}

    def run(cfg):
        key = cfg.model_dump_json()
        if key not in cache:
            res = simulate(cfg, progress=False)
            for log in res.logs:
                for arr in log.values():
                    if hasattr(arr, "flags"):
                        arr.flags.writeable = False
            cache[key] = res
        return cache[key]

    return run
