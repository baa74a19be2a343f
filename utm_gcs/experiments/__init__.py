"""Experiments of the paper, run from ``utm-gcs experiment``: they time things and draw figures,
so they live here rather than in the pure :mod:`mission` package."""

from utm_gcs.experiments.paper import PaperExperiment, run_paper_experiment

__all__ = ["PaperExperiment", "run_paper_experiment"]
