"""Run outputs written atomically (temp file + ``os.replace``) with provenance."""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import tempfile
from pathlib import Path

import numpy as np


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so readers never see a partial file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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


def provenance() -> dict:
    """Versions of Python and the numerical stack, and the git commit if available."""
    import casadi
    import scipy

    from .. import __version__

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).parent, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {"python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "casadi": casadi.__version__,
            "platoonmpc": __version__, "git_commit": commit, "machine": platform.machine()}
