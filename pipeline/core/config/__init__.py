"""Configuration: strict TOML (``strict_toml``), the typed scene config and its field table
(``config``), depth-sensor profiles (``depth_profiles``) and calibrated camera files
(``calibration``), each read with errors that name the file and the key.

May import: ``base``, ``camera``.
"""
