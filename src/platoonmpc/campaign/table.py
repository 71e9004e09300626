"""The campaign's result table: a Parquet dataset, one part file per finished run.

``DIR/results/part-<run_id>.parquet`` holds one row (:data:`METRICS`, the run's
parameters, its identity and the software versions), written atomically by the worker
as soon as the run ends, so a reader never sees half a part and a worker that dies
loses only the run it was doing. Every part of a campaign has the same schema
(:func:`schema`), so ``pandas.read_parquet(DIR / "results")`` reads the whole table.
"""

from __future__ import annotations

import functools
import io
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ..records import write_atomic
from .axes import AXES

__all__ = ["METRICS", "schema", "metrics_row", "write_part", "read_table", "finished",
           "part_path"]

_INT, _FLOAT = pa.int64(), pa.float64()
METRICS: dict[str, pa.DataType] = {
    "collisions": _INT, "lane_violations": _INT, "nan_commands": _INT, "qp_failures": _INT,
    "friction_violations": _INT, "min_gap_cog_m": _FLOAT, "min_gap_bumper_m": _FLOAT,
    "d_safe_m": _FLOAT, "spacing_error_final_max_m": _FLOAT,
    "string_stability_ratio": _FLOAT, "step_ms_median": _FLOAT, "step_ms_p99": _FLOAT,
    "messages_received": _INT, "messages_rejected": _INT, "regime_operational_s": _FLOAT,
    "regime_degraded_s": _FLOAT, "regime_acc_s": _FLOAT, "transitions": _INT,
    "steps": _INT, "interrupted": pa.bool_(),
}
"""The metric columns (``metrics.json``'s platoon keys; regimes summed over followers)."""

VERSIONS = ("platoonmpc", "python", "numpy", "scipy", "casadi", "scikit-learn", "dask",
            "distributed", "pyarrow")
_COLUMN_TYPES = {"int64": _INT, "float64": _FLOAT, "bool": pa.bool_(), "string": pa.string()}


def _version_column(name: str) -> str:
    return name.replace("-", "_") + "_version"


def schema(axes: tuple[str, ...]) -> pa.Schema:
    """The table's schema for a campaign over ``axes``."""
    fields = [("run_id", pa.string()), ("config_hash", pa.string()), ("seed", _INT)]
    fields += [(f"param_{a}", _COLUMN_TYPES[AXES[a].column]) for a in axes]
    fields += [("status", pa.string()), ("error", pa.string()), ("attempts", _INT),
               ("wall_s", _FLOAT), ("log_warnings", _INT)]
    fields += [(_version_column(v), pa.string()) for v in VERSIONS]
    fields += [("git_commit", pa.string())]
    fields += list(METRICS.items())
    return pa.schema(fields)


def metrics_row(metrics: dict | None) -> dict[str, Any]:
    """The metric columns of a run's ``metrics.json`` (all None for a failed run)."""
    if metrics is None:
        return dict.fromkeys(METRICS)
    row = {k: metrics.get(k) for k in METRICS if k in metrics}
    followers = (metrics.get("regime_time_s") or [])[1:]
    for regime in ("operational", "degraded", "acc"):
        row[f"regime_{regime}_s"] = float(sum(t[regime] for t in followers)) \
            if followers else None
    row["transitions"] = len(metrics.get("transitions") or [])
    return {k: row.get(k) for k in METRICS}


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str | None]:
    import dask
    import distributed

    from ..records import software_versions

    v = software_versions()
    v.update(dask=dask.__version__, distributed=distributed.__version__,
             pyarrow=pa.__version__)
    out = {_version_column(k): v.get(k) for k in VERSIONS}
    out["git_commit"] = v.get("git_commit")
    return out


def part_path(results: Path, run_id: str) -> Path:
    """Where run ``run_id``'s part file goes."""
    return Path(results) / f"part-{run_id}.parquet"


def write_part(results: Path, axes: tuple[str, ...], row: dict[str, Any]) -> Path:
    """Write one run's row (identity, ``param_*``, status, metrics) atomically; the
    version columns are this process's."""
    full = dict(_versions(), **row)
    sch = schema(axes)
    table = pa.Table.from_pylist([{f.name: full.get(f.name) for f in sch}], schema=sch)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    path = part_path(results, row["run_id"])
    write_atomic(path, buf.getvalue())
    return path


def finished(results: Path) -> set[str]:
    """The run ids that have a part file."""
    return {p.name[len("part-"):-len(".parquet")]
            for p in Path(results).glob("part-*.parquet")}


def read_table(results: Path, run_ids=None):
    """The table as a :class:`pandas.DataFrame` (only ``run_ids``' rows if given)."""
    import pandas as pd

    paths = sorted(Path(results).glob("part-*.parquet"))
    if run_ids is not None:
        wanted = set(run_ids)
        paths = [p for p in paths if p.name[5:-8] in wanted]
    if not paths:
        return pd.DataFrame(columns=[])
    return pq.ParquetDataset([str(p) for p in paths]).read().to_pandas()
