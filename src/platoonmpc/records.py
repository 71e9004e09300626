"""What every written file shares: atomic writes and the software versions behind it.

Every result the package writes (run outputs, figures, datasets, models) goes through
:func:`atomic_open`: the bytes go to a temporary file in the destination directory, which
then replaces the target with :func:`os.replace`, so a reader never sees a half-written
file and an interrupted run never leaves one. :func:`software_versions` is recorded in
every run's ``config.json`` and in every dataset and model header, so results can be
replayed with the same stack.
"""

from __future__ import annotations

import os
import platform
import subprocess
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_open(path: str | Path) -> Iterator[BinaryIO]:
    """Open ``path`` for binary writing; it appears whole on success, not at all on error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 would hide shared/shipped files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path) as fh:
        fh.write(data)


def software_versions() -> dict[str, str | None]:
    """Python, the numerical stack, platoonmpc, the machine type and the git commit."""
    import casadi
    import numpy
    import scipy
    import sklearn

    from . import __version__

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).parent, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {"platoonmpc": __version__, "python": platform.python_version(),
            "numpy": numpy.__version__, "scipy": scipy.__version__,
            "casadi": casadi.__version__, "scikit-learn": sklearn.__version__,
            "machine": platform.machine(), "blas": _blas(), "git_commit": commit}


def _blas() -> str | None:
    """The BLAS libraries loaded (NumPy's, SciPy's) and the CPU kernels each picked (e.g.
    ``openblas 0.3.31 SkylakeX``): a fit's last bits depend on them (gp/defaults.py)."""
    from threadpoolctl import threadpool_info

    info = [i for i in threadpool_info() if i.get("user_api") == "blas"]
    names = dict.fromkeys(" ".join(str(v) for v in (i.get("internal_api"), i.get("version"),
                                                   i.get("architecture")) if v) for i in info)
    return "; ".join(names) or None
