"""Batches of runs on Dask and their table (``platoonmpc campaign``, docs/campaign.md).

:mod:`~platoonmpc.campaign.spec` reads a spec and expands its axes into the run list,
:mod:`~platoonmpc.campaign.axes` says what each axis sets in a run's configuration,
:mod:`~platoonmpc.campaign.table` writes and reads the result table (one Parquet part
per run), :mod:`~platoonmpc.campaign.engine` runs the campaign on a Dask cluster.
"""

from .spec import CampaignSpec, PlannedRun, load_spec, plan_runs

__all__ = ["CampaignSpec", "PlannedRun", "load_spec", "plan_runs"]
