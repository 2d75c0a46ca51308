"""Bad user input in ``train/``: the runner's exception types under the trainer's names.

``pipeline.core.base.runner`` maps ``InputError`` (the runner's ``BadInput``, of which
``ConfigError`` is one) and ``MissingInput`` (a named file that does not exist) to one
``error: ...`` line and exit status 2; any other exception is a failure (exit status 1).
"""

from __future__ import annotations

from pipeline.core.base.runner import BadInput, MissingInput

__all__ = ["InputError", "MissingInput"]

# One concept, one class: a config value, a data or annotation file, a checkpoint or a weight
# file the user gave that cannot be used; the message names it.
InputError = BadInput
