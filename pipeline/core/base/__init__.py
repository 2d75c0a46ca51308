"""What every stage shares: the one command runner and its exit codes (``runner``), and strict
JSON, atomic writes and hashes (``fileio``).

The lowest stage: imports nothing from the rest of ``pipeline.core``.
"""
