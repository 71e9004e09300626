"""Shared file plumbing of the GP package: errors, atomic ``.npz`` writes, header checks.

Both file kinds of :mod:`platoonmpc.gp` (residual datasets and trained models) are NumPy
``.npz`` archives holding named arrays plus one array ``header``: a JSON string with at
least ``format`` (the file kind) and ``version`` (an integer). Writes go to a temporary
file in the destination directory followed by :func:`os.replace`, so a reader never sees
a half-written file.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import PlatoonMPCError
from ..records import atomic_open


class GPModelError(PlatoonMPCError, ValueError):
    """A GP model file is missing, corrupt, of another version, or mismatched."""


class GPDataError(PlatoonMPCError, ValueError):
    """A residual dataset is missing, corrupt, or has inconsistent arrays."""


def write_npz_atomic(path: str | Path, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` and the JSON ``header`` to ``path`` (compressed ``.npz``), atomically."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
    with atomic_open(path) as fh:
        np.savez_compressed(fh, header=np.array(json.dumps(header, sort_keys=True)), **arrays)
    return path


def read_npz(
    path: str | Path, fmt: str, version: int | tuple[int, ...], required: dict[str, int],
    error: type[Exception], hint: dict[int, str] | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read an archive written by :func:`write_npz_atomic` and check its envelope.

    Parameters
    ----------
    path : path-like
        The ``.npz`` file.
    fmt, version : str, int or tuple of int
        Expected ``header["format"]`` and the supported ``header["version"]`` value(s).
    required : dict
        Array name -> number of dimensions; each must be present, numeric and finite.
    error : exception class
        Raised (with the file name and the problem) on any failure.
    hint : dict, optional
        Unsupported version -> what to do about it (appended to the error).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise error(f"{path}: file not found") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise error(f"{path}: not a readable .npz archive ({err})") from None
    if "header" not in data:
        raise error(f"{path}: no 'header' entry; not a platoonmpc {fmt} file")
    try:
        header = json.loads(str(data.pop("header")))
    except json.JSONDecodeError as err:
        raise error(f"{path}: header is not valid JSON ({err.msg})") from None
    if not isinstance(header, dict) or header.get("format") != fmt:
        got = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise error(f"{path}: header format is {got!r}, expected {fmt!r}")
    versions = (version,) if isinstance(version, int) else tuple(version)
    got = header.get("version")
    if got not in versions:
        extra = (hint or {}).get(got)
        raise error(f"{path}: {fmt} version {got!r} is not supported (this platoonmpc reads "
                    f"version {' or '.join(map(str, versions))})" + (f"; {extra}" if extra else ""))
    for name, ndim in required.items():
        if name not in data:
            raise error(f"{path}: array '{name}' is missing")
        arr = data[name]
        if arr.ndim != ndim or not np.issubdtype(arr.dtype, np.number):
            raise error(f"{path}: array '{name}' must be a {ndim}-D numeric array, "
                        f"got shape {arr.shape} dtype {arr.dtype}")
        if not np.all(np.isfinite(arr)):
            raise error(f"{path}: array '{name}' contains NaN or infinite values")
    return header, data
