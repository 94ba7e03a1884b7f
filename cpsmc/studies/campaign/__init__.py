"""Monte Carlo campaigns: the spec (:mod:`.spec`), one chunk of runs (:mod:`.chunks`),
where chunks run (:mod:`.executors`), the run into a folder (:mod:`.runner`), the
checksummed Parquet store (:mod:`.data`) and the report (:mod:`.report`)."""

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
