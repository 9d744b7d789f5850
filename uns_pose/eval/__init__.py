"""Evaluation (the only code that reads labels)."""
