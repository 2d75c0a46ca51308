"""Occlusion targets: choosing drops that reach a distribution of occlusion rates
(``occlusion_target``), a distribution read from existing annotations (``occlusion_like``),
what the choice changed besides occlusion (``occlusion_effects``) and the checker's lines
about it (``occlusion_report``).

May import: ``base`` to ``annotation``.
"""
