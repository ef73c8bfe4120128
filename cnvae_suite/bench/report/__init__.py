"""Reporting: tables, figures, statistics, provenance, the paper's numbers, console summaries, docs/results.md."""
