"""Fault campaigns (`hexftc campaign`, docs/campaigns.md): a spec (`spec`), its cases as
scenario files (`cases`), the engines that fly them (`engine`: local process pool or Dask),
per-case results and results.csv (`results`), and the report with heatmaps (`report`).

    from hexftc.campaign import load_spec, generate_cases, run_campaign
    run_campaign("sitl/campaigns/smoke.toml", "runs/smoke", workers=2)   # -> exit code
"""

from hexftc.campaign.cases import Case, generate_cases
from hexftc.campaign.command import run_campaign
from hexftc.campaign.results import read_csv
from hexftc.campaign.spec import Spec, SpecError, load_spec

__all__ = ["Case", "Spec", "SpecError", "generate_cases", "load_spec", "read_csv", "run_campaign"]
