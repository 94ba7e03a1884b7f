"""Monte Carlo campaigns: the spec (:mod:`~cpsmc.studies.campaign.spec`), one chunk of runs (:mod:`~cpsmc.studies.campaign.chunks`),
where chunks run (:mod:`~cpsmc.studies.campaign.executors`), the run into a folder (:mod:`~cpsmc.studies.campaign.runner`), the
checksummed Parquet store (:mod:`~cpsmc.studies.campaign.data`) and the report (:mod:`~cpsmc.studies.campaign.report`)."""

from __future__ import annotations

from .chunks import run_chunk
from .data import CampaignError, load_table
from .report import write_report
from .runner import CampaignInterrupted, run_campaign
from .spec import CampaignSpec, load_spec, parse_spec

__all__ = [
    "CampaignError",
    "CampaignInterrupted",
    "CampaignSpec",
    "load_spec",
    "load_table",
    "parse_spec",
    "run_campaign",
    "run_chunk",
    "write_report",
]
