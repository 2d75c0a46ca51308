"""The one exception type for bad user input in ``train/``.

A command line maps ``InputError`` (with ``ConfigError`` and ``FileNotFoundError``) to
``error: ...`` and exit status 2; any other exception is a failure: its traceback is shown
and the exit status is 1.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: a config value, a data or annotation file, a checkpoint or a
    weight file; the message names it."""
