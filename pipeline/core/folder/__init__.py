"""The dataset folder: where each file lives (``layout``), crash-safe writes into it
(``writer``), reading it back and the rules for writing into one (``dataset``), what its
inputs were (``fingerprint``) and one process at a time (``lock``).

May import: ``base`` to ``targets``.
"""
