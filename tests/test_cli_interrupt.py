"""Ctrl-C (issue 11, item 2): a real SIGINT to the command-line process.

A run stops within one step, writes what it did (atomically) marked ``"interrupted":
true``, prints one line and exits 130 — with the RTI controller and with the NMPC, whose
IPOPT would otherwise swallow the interrupt and carry on. ``bench`` and ``gp`` stop with
one line and 130 too.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

CLI = [sys.executable, "-m", "platoonmpc"]
pytestmark = pytest.mark.alone  # deadlines after the signal: no other test meanwhile


def start(*args, cwd=None):
    return subprocess.Popen([*CLI, *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)


def interrupt_at_progress(proc, percent: int = 10, timeout: float = 300.0) -> list[str]:
    """Read stderr until the progress line of ``percent`` %, then send SIGINT; return the
    lines read so far."""
    lines, t0 = [], time.monotonic()
    for line in proc.stderr:
        lines.append(line.rstrip("\n"))
        if f"{percent:3d} % (" in line:
            proc.send_signal(signal.SIGINT)
            return lines
        assert time.monotonic() - t0 < timeout, lines
    raise AssertionError(f"no {percent} % line; exit {proc.wait()}: {lines}")


def finish(proc, timeout=60):
    out, err = proc.communicate(timeout=timeout)
    return out, [ln for ln in err.splitlines() if ln.strip()]


@pytest.mark.parametrize("scenario, args", [
    ("plf-speed-change", ["--cars", "3"]),                    # RTI, a platoon
    ("single-braking", ["--controller", "nmpc"]),             # IPOPT inside every step
])
def test_ctrl_c_stops_the_run_and_writes_what_was_done(tmp_path, scenario, args):
    out = tmp_path / "run"
    proc = start("run", scenario, *args, "--out", out)
    before = interrupt_at_progress(proc)
    t_sig = time.monotonic()
    stdout, after = finish(proc)
    assert time.monotonic() - t_sig < 30  # the data and no figures
    assert proc.returncode == 130, after
    assert len(after) == 1 and "Traceback" not in "".join(after), after
    assert after[0].startswith("platoonmpc: interrupted at t = ") and str(out) in after[0]
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "metrics.json",
                                                     "timeseries.csv"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    metrics = json.loads((out / "metrics.json").read_text())
    config = json.loads((out / "config.json").read_text())
    assert metrics["interrupted"] is True and config["interrupted"] is True
    total = int(round(config["run"]["scenario"]["duration_s"] / config["run"]["controller"]["Ts"]))
    done = int(before[-1].split("(")[1].split("/")[0])       # steps at the 10 % line
    # stopped soon after the signal, which the test sends after reading the progress line
    # through a pipe: on a loaded machine a fast loop runs on for a few tenths of a second
    assert done <= metrics["steps"] <= done + max(3, total // 5) < total
    assert metrics["qp_failures"] == 0  # the solver was not interrupted mid-step
    rows = (out / "timeseries.csv").read_text().splitlines()
    cars = metrics.get("cars", 1)
    assert len(rows) == 1 + cars * metrics["steps"]
    # what was written is a valid run: it reads back and replays the same configuration
    import platoonmpc

    back = platoonmpc.load_run(out)
    assert back.interrupted and len(back.timeseries) == cars * metrics["steps"]


def test_ctrl_c_during_bench_is_one_line_and_exit_130():
    proc = start("bench", "--quick")
    time.sleep(4.0)  # inside the first closed loops or building a controller (the
    # whole --quick bench takes ≈ 12 s here)
    assert proc.poll() is None, "bench --quick ended before the interrupt"
    proc.send_signal(signal.SIGINT)
    t_sig = time.monotonic()
    stdout, err = finish(proc)
    assert time.monotonic() - t_sig < 10
    assert proc.returncode == 130, err
    # before it, the bench's own log (a back-end's failed steps) may have printed
    assert "interrupted" in err[-1] and not any("interrupted" in ln for ln in err[:-1]), err
    # nothing of the benchmark on stdout; OSQP's C library prints one line of its own when
    # the Ctrl-C lands inside its solve (the back-end then hands the signal on)
    assert "Traceback" not in "\n".join(err)
    assert [ln for ln in stdout.splitlines() if ln.strip() != "Solver interrupted"] == []


def test_ctrl_c_during_gp_collect_leaves_no_file(tmp_path):
    proc = start("gp", "collect", "--duration", 100000, "--out", "data.npz", cwd=tmp_path)
    time.sleep(6.0)
    assert proc.poll() is None
    proc.send_signal(signal.SIGINT)
    t_sig = time.monotonic()
    stdout, err = finish(proc)
    assert time.monotonic() - t_sig < 5
    assert proc.returncode == 130, err
    assert len(err) == 1 and "interrupted" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_without_the_cli_the_library_installs_no_signal_handler():
    import platoonmpc
    from platoonmpc.sim.scenario import load_run_config, scenario_file

    before = signal.getsignal(signal.SIGINT)
    run = load_run_config(scenario_file("single-braking")).replace(scenario={"duration_s": 0.3})
    seen = []
    platoonmpc.simulate(run, progress=lambda k, n: seen.append(signal.getsignal(signal.SIGINT)))
    assert seen and all(h is before for h in seen)
    r = platoonmpc.run("single-braking", duration_s=0.3, interruptible=True)
    assert not r.interrupted and signal.getsignal(signal.SIGINT) is before
