"""Loops that own time: evaluation, training runs, presets, reports."""
