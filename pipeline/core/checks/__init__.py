"""The checker's judgements of a dataset folder (``checks``, ``geometry_checks``,
``depth_sensor_checks``) and its pictures (``pictures``).

May import: ``base`` to ``folder``.
"""
