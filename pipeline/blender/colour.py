"""Colour management: how a render's scene-linear light becomes the sRGB image the dataset stores.

Set from the preset (``render.view_transform``, ``look``, ``exposure``, ``gamma``) and fixed
where the preset has nothing to choose: the sRGB display (the PNGs are sRGB), no white
balance (Blender 4.3+), no curves, no HDR view. (The 8-bit dither is the scene's
``render.dither_intensity``, 1 in every Blender version and scene kind.) Nothing is
inherited: a factory scene's view transform is AgX, which desaturates bright colours, a new
scene's white balance differs from the factory one's, and 4.2 has no white balance at all.
"""

from __future__ import annotations

__all__ = ["configure_colour", "VIEW_TRANSFORMS"]

VIEW_TRANSFORMS = {"standard": "Standard", "agx": "AgX", "filmic": "Filmic",
                   "khronos_pbr_neutral": "Khronos PBR Neutral"}
_LOOKS = {"none": "None", "punchy": "Punchy", "high_contrast": "High Contrast", "low_contrast": "Low Contrast"}


def configure_colour(scene, render_cfg) -> None:
    """Write the preset's colour management on ``scene``. ValueError names ``render.look`` when
    the view transform has no such look (AgX has Punchy, Filmic and AgX the contrast looks)."""
    scene.display_settings.display_device = "sRGB"
    vs = scene.view_settings
    view = VIEW_TRANSFORMS[render_cfg.view_transform]
    vs.view_transform = view
    look = _LOOKS[render_cfg.look]
    for name in ((look,) if look == "None" else (f"{view} - {look}", look)):  # AgX names its looks "AgX - ..."
        try:
            vs.look = name
            break
        except TypeError:
            continue
    else:
        raise ValueError(f"render.look: the {view} view transform has no {look!r} look")
    vs.exposure = render_cfg.exposure
    vs.gamma = render_cfg.gamma
    vs.use_curve_mapping = False
    if hasattr(vs, "use_white_balance"):  # 4.3+
        vs.use_white_balance = False
    if hasattr(vs, "use_hdr_view"):
        vs.use_hdr_view = False
