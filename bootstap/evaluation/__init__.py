"""Evaluation: TAP-Vid metrics, label-free metrics, predictors, baselines, the training hook."""
