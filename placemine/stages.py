"""Adapters from the pipeline's context to each package's ``run_<stage>`` (filled in as stages land)."""
