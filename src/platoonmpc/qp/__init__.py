"""QP back-ends behind one interface (``OcpQp`` in, ``QpSolution`` out)."""

from .base import QpSolver, make_solver
from .ocp import OcpDims, OcpQp, QpSolution, QpStatus

__all__ = ["OcpDims", "OcpQp", "QpSolution", "QpStatus", "QpSolver", "make_solver"]
