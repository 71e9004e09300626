"""Run outputs (JSON, CSV), written atomically through :mod:`platoonmpc.records`."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from ..records import write_atomic


def write_json(path: Path, obj) -> None:
    """Atomic, pretty JSON."""
    write_atomic(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def write_csv(path: Path, series: dict[str, np.ndarray]) -> None:
    """Atomic CSV, one column per series (full float precision)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    keys = list(series)
    w.writerow(keys)
    w.writerows(zip(*(np.asarray(series[k]).tolist() for k in keys)))
    write_atomic(path, buf.getvalue().encode())
