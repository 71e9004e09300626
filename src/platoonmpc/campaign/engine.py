"""Running a campaign on Dask distributed: submission, retries, progress, resume.

Each run is one task, :func:`execute_run`, sent to a worker with its full configuration;
the worker runs it and writes its part file itself (:mod:`~platoonmpc.campaign.table`),
so the client holds nothing that a crash could lose. Runs whose part file exists are
skipped (by content: the part is named after the configuration's hash). A run whose
worker dies is run again: the scheduler reschedules it (up to its
``distributed.scheduler.allowed-failures``), and when it gives up (``KilledWorker``) the
client submits it anew, at most :data:`RESUBMITS` times, before writing a ``failed`` row.
An exception inside a run (the simulation's) is not retried: the worker writes the row
with ``status = "failed"`` and the error; ``retries`` covers the rest (a failed write).
Every start of a run is counted in ``DIR/.attempts/<run_id>`` (one byte per start, made
before the run) so ``attempts`` counts the starts killed with their worker too.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

from ..errors import ConfigError
from ..records import write_atomic
from .spec import CampaignSpec, PlannedRun, plan_runs
from .table import finished, metrics_row, read_table, write_part

__all__ = ["run_campaign", "execute_run", "summarize", "RESUBMITS", "WORKER_ENV"]

RESUBMITS = 2
"""Times the client submits a run again after the scheduler gave up on it (KilledWorker)."""
RETRIES = 2
"""Dask ``retries`` of a task that raised (the run's own errors are caught inside it)."""
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""The embedded cluster's worker environment: one BLAS thread (one run per core)."""


# ---------------------------------------------------------------------- worker side
def _count_start(attempts_dir: Path, run_id: str) -> int:
    attempts_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(attempts_dir / run_id, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)
    try:
        os.write(fd, b".")
        return os.fstat(fd).st_size
    finally:
        os.close(fd)


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@contextmanager
def _notices() -> Iterator[list[logging.LogRecord]]:
    """The package's log records during one run, kept from the worker's stderr (a
    campaign's thousand runs would flood it; the row counts the warnings instead)."""
    logger = logging.getLogger("platoonmpc")
    handler, propagate = _Collect(), logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield handler.records
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def execute_run(task: dict[str, Any]) -> dict[str, Any]:
    """Run one campaign run on this worker and write its part file; returns its row.

    ``task``: ``run_id``, ``config_hash``, ``values`` (axis values), ``config`` (the
    RunConfig as JSON data), ``out`` (the campaign folder), ``axes``, ``run_folder``.
    """
    from ..api import execute
    from ..config import build
    from ..sim.scenario import RunConfig

    out = Path(task["out"])
    attempts = _count_start(out / ".attempts", task["run_id"])
    t0 = time.perf_counter()
    metrics, error = None, None
    with _notices() as notices:
        try:
            run = execute(build(RunConfig, task["config"]))
            metrics = run.metrics
            if task["run_folder"]:
                run.save(out / "runs" / task["run_id"], figures=False, force=True)
        except Exception as err:  # the run's own failure is a result: one failed row
            error = f"{type(err).__name__}: {err}"
    row = _row(task, attempts, time.perf_counter() - t0, metrics, error)
    row["log_warnings"] = sum(r.levelno >= logging.WARNING for r in notices)
    write_part(out / "results", tuple(task["axes"]), row)
    return row


def _row(task: dict, attempts: int, wall_s: float, metrics: dict | None,
         error: str | None) -> dict[str, Any]:
    row = {"run_id": task["run_id"], "config_hash": task["config_hash"],
           "seed": task["config"]["scenario"]["seed"],
           "status": "ok" if error is None else "failed", "error": error or "",
           "attempts": attempts, "wall_s": wall_s}
    row.update({f"param_{a}": task["values"].get(a) for a in task["axes"]})
    row.update(metrics_row(metrics))
    return row


# ---------------------------------------------------------------------- client side
@contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A client of the cluster at ``scheduler``, or of an embedded LocalCluster
    (``workers`` processes of one thread; every server, the scheduler's HTTP/dashboard
    port included, on 127.0.0.1, the HTTP port a free one)."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as err:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({err})") from None
        try:
            yield client
        finally:
            client.close()
        return
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address="127.0.0.1:0",
                      env=dict(WORKER_ENV), silence_logs=logging.ERROR) as cluster, \
            Client(cluster) as client:
        yield client


def _check_out(out: Path, spec: CampaignSpec) -> None:
    """Refuse a folder that holds another campaign (its table would mix two schemas)."""
    path = out / "spec.json"
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text())
        name, axes = old["spec"]["name"], tuple(old["axes"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ConfigError(f"--out {out}: spec.json unreadable ({err}); use another --out") \
            from None
    if (name, axes) != (spec.name, spec.axes):
        raise ConfigError(f"--out {out} holds campaign {name!r} over axes {list(axes)}, "
                          f"not {spec.name!r} over {list(spec.axes)}; use another --out")


def _task(run: PlannedRun, out: Path, axes: tuple[str, ...], run_folder: bool) -> dict:
    return {"run_id": run.run_id, "config_hash": run.config_hash, "values": run.values,
            "config": run.config.model_dump(mode="json"), "out": str(out),
            "axes": list(axes), "run_folder": run_folder}


def run_campaign(spec: CampaignSpec, out: str | Path, *, scheduler: str | None = None,
                 workers: int | None = None, run_folders: bool = False,
                 retry_failed: bool = False,
                 progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run the campaign's runs that are not in ``out``'s table yet; return the summary.

    Parameters
    ----------
    out : path
        The campaign folder: ``results/`` (the table), ``spec.json``, ``summary.json``,
        with ``run_folders`` also ``runs/<run_id>/`` (each run's folder, no figures).
    scheduler : str, optional
        A Dask scheduler's address (``tcp://HOST:PORT``); default: an embedded
        LocalCluster of ``workers`` processes (default: one per core).
    retry_failed : bool
        Run again the runs whose row says ``failed`` (default: keep them).
    progress : callable, optional
        ``progress(done, total)`` after each run of this invocation.
    """
    t0 = time.perf_counter()
    out = Path(out)
    plan = plan_runs(spec)
    _check_out(out, spec)
    results = out / "results"
    results.mkdir(parents=True, exist_ok=True)
    from .axes import AXES

    write_atomic(out / "spec.json", json.dumps(
        {"spec": spec.model_dump(mode="json"), "axes": list(spec.axes),
         "axes_config": {a: AXES[a].sets for a in spec.axes}, "runs": len(plan),
         "run_ids": [r.run_id for r in plan]}, indent=2).encode())
    ids = [r.run_id for r in plan]
    done = finished(results) & set(ids)
    if retry_failed and done:
        table = read_table(results, done)
        done -= set(table.loc[table.status == "failed", "run_id"])
    todo = [r for r in plan if r.run_id not in done]
    if todo:
        n_workers = min(workers or os.cpu_count() or 1, len(todo)) if scheduler is None \
            else None
        with dask_client(scheduler, n_workers) as client:
            _submit_all(client, todo, out.resolve(), spec.axes, run_folders, progress)
    summary = summarize(read_table(results, ids), results, skipped=len(done),
                        executed=len(todo), wall_s=time.perf_counter() - t0)
    write_atomic(out / "summary.json", json.dumps(summary, indent=2).encode())
    return summary


def _submit_all(client, todo: list[PlannedRun], out: Path, axes: tuple[str, ...],
                run_folders: bool, progress) -> None:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    tasks = {r.run_id: _task(r, out, axes, run_folders) for r in todo}
    resubmits = dict.fromkeys(tasks, 0)

    def submit(run_id: str):
        key = f"platoonmpc-run-{run_id}-{resubmits[run_id]}"
        return client.submit(execute_run, tasks[run_id], key=key, retries=RETRIES,
                             pure=False)

    futures = {submit(i): i for i in tasks}
    pending = as_completed(futures)
    done = 0
    for fut in pending:
        run_id = futures.pop(fut)
        if fut.status == "error":
            err = fut.exception()
            if isinstance(err, KilledWorker) and resubmits[run_id] < RESUBMITS:
                resubmits[run_id] += 1
                again = submit(run_id)
                futures[again] = run_id
                pending.add(again)
                continue
            _write_failed(tasks[run_id], out, f"{type(err).__name__}: {err}")
        fut.release()
        done += 1
        if progress is not None:
            progress(done, len(tasks))


def _write_failed(task: dict, out: Path, error: str) -> None:
    """The row of a run no worker could finish, written by the client."""
    starts = out / ".attempts" / task["run_id"]
    attempts = starts.stat().st_size if starts.is_file() else 0
    write_part(out / "results", tuple(task["axes"]), _row(task, attempts, float("nan"),
                                                          None, error))


def summarize(table, results: Path, *, skipped: int, executed: int,
              wall_s: float) -> dict[str, Any]:
    """The campaign summary over ``table`` (this campaign's rows)."""
    def total(col: str) -> int:
        return int(table[col].fillna(0).sum()) if len(table) else 0

    failed = int((table["status"] == "failed").sum()) if len(table) else 0
    return {"runs": int(len(table)), "skipped": skipped, "executed": executed,
            "failed": failed, "collisions": total("collisions"),
            "lane_violations": total("lane_violations"),
            "nan_commands": total("nan_commands"), "qp_failures": total("qp_failures"),
            "wall_s": round(wall_s, 3),
            "runs_per_min": round(60.0 * executed / wall_s, 2) if wall_s > 0 else None,
            "results": str(results)}


def line_progress(name: str, every: float = 0.1, stream=None) -> Callable[[int, int], None]:
    """``progress(done, total)`` printing one line every ``every`` of the runs."""
    stream = stream or sys.stderr
    t0, mark = time.perf_counter(), [every]

    def report(done: int, total: int) -> None:
        if done / total + 1e-12 < mark[0] and done != total:
            return
        while mark[0] <= done / total + 1e-12:
            mark[0] += every
        print(f"{name}: {100 * done / total:3.0f} % ({done}/{total} runs, "
              f"{time.perf_counter() - t0:.0f} s)", file=stream, flush=True)
    return report
