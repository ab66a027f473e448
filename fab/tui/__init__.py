"""The terminal UI: one Textual app that walks from photos to a finished print.

It owns no pipeline logic: every step calls the same functions the CLI calls and adds only
presentation, workers for long jobs, and the memory of last choices (config.py).
"""
