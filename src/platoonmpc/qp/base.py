"""The narrow QP interface: :class:`OcpQp` in, :class:`QpSolution` out.

A back-end is built once for an :class:`~platoonmpc.qp.ocp.OcpDims` (so it may analyse
the structure and allocate), then :meth:`QpSolver.solve` is called every control step.
The controller never looks past this interface; back-ends are chosen by name from the
configuration through :func:`make_solver`.
"""

from __future__ import annotations

import abc

from ..errors import UnknownNameError
from .ocp import OcpDims, OcpQp, QpSolution


class QpSolver(abc.ABC):
    """Abstract OCP-QP back-end.

    Parameters
    ----------
    dims : OcpDims
        Structure of every QP this instance will solve.
    tol : float
        Primal/dual/complementarity tolerance of the back-end.
    max_iter : int
        Iteration limit.
    """

    name: str = "abstract"
    condensed: bool = False  # True: also solves a CondensedQp (solve_condensed)

    def __init__(self, dims: OcpDims, tol: float = 1e-6, max_iter: int = 50):
        self.dims = dims
        self.tol = float(tol)
        self.max_iter = int(max_iter)

    @abc.abstractmethod
    def solve(self, qp: OcpQp) -> QpSolution:
        """Solve one QP; never raises on numerical trouble (status says so)."""

    def advance(self) -> None:
        """The next QP belongs to the next control step (receding horizon).

        A back-end whose warm start moves by one stage does so on the first QP after this
        call and keeps it on further QPs of the same step (SQP passes). Back-ends whose
        ``advance`` is never called treat every QP as a new step. Default: nothing.
        """


BACKENDS = ("hpipm", "daqp", "osqp", "clarabel")


def make_solver(name: str, dims: OcpDims, **options) -> QpSolver:
    """Instantiate the back-end called ``name`` (one of :data:`BACKENDS`).

    Back-ends with ``condensed = True`` also offer ``solve_condensed(CondensedQp)``,
    the fast path of the controller.
    """
    from .clarabel_backend import ClarabelSolver
    from .daqp_backend import DaqpSolver
    from .hpipm import HpipmSolver
    from .osqp_backend import OsqpSolver

    registry = {"hpipm": HpipmSolver, "clarabel": ClarabelSolver, "daqp": DaqpSolver,
                "osqp": OsqpSolver}
    try:
        cls = registry[name]
    except KeyError:
        raise UnknownNameError(f"unknown QP back-end {name!r}; choose from {sorted(registry)}") from None
    return cls(dims, **options)
