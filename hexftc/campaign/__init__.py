"""Fault campaigns (`hexftc campaign`): a spec (`spec`), its cases as scenario files (`cases`),
the engines that fly them (`engine`: local process pool or Dask), per-case results and
results.csv (`results`), and the report with heatmaps (`report`). docs/campaigns.md."""
