"""The reproduction report (``platoonmpc report``): the paper's scenarios run (or read),
its claims about Figs. 2–5 and the QP time measured on them, the ablations it lacks (GP
on vs off, RTI vs full NMPC, PF vs PLF vs bidirectional, ACC vs PLF) and a campaign's
plots against the V2V loss rate, as one offline HTML page and ``claims.json``.

:mod:`~platoonmpc.report.claims` (each claim's criterion), :mod:`~.suite` (the runs),
:mod:`~.ablations` (comparison tables), :mod:`~.figures` and :mod:`~.campaign_plots`
(the report's own figures), :mod:`~.page` (HTML), :mod:`~.build` (all of it, written
atomically). docs/report.md describes the criteria.
"""

from .build import write_report
from .claims import Claim

__all__ = ["write_report", "Claim"]
