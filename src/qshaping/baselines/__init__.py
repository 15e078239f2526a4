"""Baselines from well-kept libraries, on our protocol (run folder, evaluation, checkpoints, resume)."""
