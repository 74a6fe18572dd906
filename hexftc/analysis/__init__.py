"""Offline analysis of a run: summary metrics, the run model, figures, the report, the
attainable-set drawing. Reads what the processes streamed (`hexftc.outputs`)."""
