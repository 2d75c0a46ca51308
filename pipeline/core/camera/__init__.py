"""The camera model: pinhole projection in the OpenCV convention with its distortion
(``geometry``), and a calibrated lens's distortion put on the renderer's pinhole images
(``distortion``).

May import: ``base``.
"""
