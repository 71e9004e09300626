"""``platoonmpc run SCENARIO --net MODE``: the world here and N car processes on loopback.

The world (:class:`.world.WorldProcess`) runs in the calling process and listens on a
free loopback port (or, with ``connect``, joins an existing Zenoh network); each car is
``python -m platoonmpc car --config <resolved config> --id i --run-id R --connect E``, so
every process runs exactly the world's configuration (HELLO checks its digest). When the
world is done, the car processes have exited on its END; any that has not within
``exit_s`` is terminated, then killed: no process outlives the call.
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import tempfile
from pathlib import Path

from ..sim.scenario import RunConfig
from .keys import check_run_id
from .session import LOOPBACK, free_port

__all__ = ["execute_networked", "car_command"]


def car_command(config: str | Path, car: int, run_id: str, mode: str,
                connect: list[str]) -> list[str]:
    """The command line of car process ``car``."""
    cmd = [sys.executable, "-m", "platoonmpc", "car", "--config", str(config), "--id",
           str(car), "--run-id", run_id, "--net", mode]
    for ep in connect:
        cmd += ["--connect", ep]
    return cmd


def execute_networked(cfg: RunConfig, *, mode: str, connect: list[str] = (),
                      run_id: str | None = None, progress=None, join_s: float = 180.0,
                      exit_s: float = 30.0, log=sys.stderr):
    """Run a resolved configuration with the world here and one process per car.

    Returns
    -------
    Run
        As :func:`platoonmpc.api.execute`, its metrics with ``deadline_misses``,
        ``v2v_latency_ms_median``, ``v2v_latency_ms_p99`` and ``net``.

    Raises
    ------
    NetError
        A car process failed, left a lockstep run or did not answer in time.
    """
    from ..api import Run, check_run
    from ..mpc.gp_layer import model_file
    from ..records import software_versions
    from ..sim.outcome import run_metrics
    from .world import WorldProcess

    check_run(cfg)
    run_id = check_run_id(run_id or f"{cfg.scenario.name}-{secrets.token_hex(3)}")
    if connect:
        listen, endpoints = [], list(connect)
    else:
        ep = f"tcp/{LOOPBACK}:{free_port()}"
        listen, endpoints = [ep], [ep]
    procs: list[subprocess.Popen] = []
    with tempfile.TemporaryDirectory(prefix="platoonmpc-net-") as tmp:
        config = Path(tmp) / "config.json"
        config.write_text(json.dumps({"run": cfg.model_dump(mode="json")}))

        def start_cars():
            print(f"platoonmpc: world of run {run_id} on {endpoints[0]} ({mode}); starting "
                  f"{cfg.scenario.n_cars} car processes", file=log, flush=True)
            env = dict(os.environ, PYTHONUNBUFFERED="1")
            for i in range(cfg.scenario.n_cars):
                # their own session: a terminal's Ctrl-C reaches the world only, which
                # ends the run at a step boundary and sends END
                procs.append(subprocess.Popen(car_command(config, i, run_id, mode, endpoints),
                                              stdin=subprocess.DEVNULL,
                                              stdout=subprocess.DEVNULL, env=env,
                                              start_new_session=True))

        world = WorldProcess(cfg, run_id=run_id, mode=mode, listen=listen, connect=connect,
                             join_s=join_s, progress=progress, log=log)
        try:
            result, net = world.serve(on_open=start_cars)
        finally:
            codes = _reap(procs, exit_s)
    meta = {"provenance": software_versions(),
            "net": {"mode": mode, "run_id": run_id, "endpoint": endpoints[0],
                    "car_exit_codes": codes}}
    if cfg.controller.gp.enabled:
        meta["gp_model"] = model_file(cfg.controller.gp)
    metrics = run_metrics(result, cfg)
    metrics["interrupted"] = bool(result.interrupted)
    metrics.update(net)
    metrics["net"]["car_exit_codes"] = codes
    return Run(cfg, metrics, result=result, meta=meta)


def _reap(procs: list[subprocess.Popen], exit_s: float) -> list[int | None]:
    """Wait for the car processes (``exit_s`` in all), then terminate and kill the rest;
    their exit codes."""
    import time

    end = time.monotonic() + exit_s
    for p in procs:
        try:
            p.wait(timeout=max(end - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    return [p.returncode for p in procs]
