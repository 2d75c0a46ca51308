"""From the render's passes to what a camera delivers: Blender's EXR passes decoded
(``exr``), what a real RGB camera adds (``camera_effects``), a time-of-flight camera
(``tof``), active stereo's pure half (``stereo``) and the depth sensor's stored image
(``depth_sensor``).

May import: ``base``, ``camera``, ``config``, ``scene``.
"""
