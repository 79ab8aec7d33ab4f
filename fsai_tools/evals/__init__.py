"""Evaluation runners: load a dataset, run pipelines, score with metrics/, write reports."""
