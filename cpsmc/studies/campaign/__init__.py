"""Monte Carlo campaigns: the spec (:mod:`.spec`), the chunked Parquet store (:mod:`.data`)
and the report (:mod:`.report`)."""

from __future__ import annotations

from .data import CampaignError, load_table
from .report import write_report
from .spec import CampaignInterrupted, CampaignSpec, load_spec, parse_spec, run_campaign

__all__ = ["CampaignError", "CampaignInterrupted", "CampaignSpec", "load_spec", "load_table", "parse_spec",
           "run_campaign", "write_report"]
