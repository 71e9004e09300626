"""Scenarios, closed-loop runner, metrics and run outputs."""
