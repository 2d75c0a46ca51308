"""Occlusion targets: choosing drops that reach a distribution of occlusion rates
(``occlusion_target``), a distribution read from existing annotations (``occlusion_like``),
what the choice changed besides occlusion (``occlusion_effects``), the checker's lines
about it (``occlusion_report``) and a run's saved calibration, ``DIR/occlusion.json``
(``occlusion_calibration``).

May import: ``base`` to ``annotation``.
"""
