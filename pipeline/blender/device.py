"""Which device Cycles renders on, and whether this build can denoise.

The device lives in Blender's preferences (the Cycles add-on's compute device type and its
device toggles), not in the scene, so it outlives a render: ``pick_device`` writes them only
when it finds a GPU, and ``settings.settings_preserved`` puts them back for renders in a
file the artist owns.
"""

from __future__ import annotations

import bpy

from ..core.run.quiet import blender_quiet

__all__ = ["cycles_preferences", "device_state", "set_device_state", "pick_device", "gpu_backend",
           "forget_device_choice", "denoiser_available"]

_BACKENDS = ("OPTIX", "CUDA", "HIP", "METAL", "ONEAPI")
_CHOICE = {}  # preference -> "GPU" / "CPU", and "backend" -> the GPU backend found


def cycles_preferences():
    """The Cycles add-on's preferences, or None where the add-on is off."""
    try:
        return bpy.context.preferences.addons["cycles"].preferences
    except KeyError:
        return None


def device_state(prefs) -> tuple:
    """(compute device type, {(device id, type): use}) of Cycles preferences ``prefs``."""
    return prefs.compute_device_type, {(d.id, d.type): d.use for d in prefs.devices}


def set_device_state(prefs, state) -> None:
    """Write a ``device_state`` result back into ``prefs``."""
    backend, uses = state
    try:
        prefs.compute_device_type = backend
    except TypeError:
        pass
    for d in prefs.devices:
        if (d.id, d.type) in uses:
            d.use = uses[(d.id, d.type)]


def pick_device(preference: str) -> str:
    """'GPU' when asked for or found ('auto'), else 'CPU'; enables every GPU Cycles sees.

    The preferences (compute device type, device toggles) are written only when a GPU is
    found, and then ``settings_preserved`` puts them back afterwards; finding none leaves
    them exactly as they were. The answer is kept until ``forget_device_choice``.
    """
    if preference == "cpu":
        return "CPU"
    if preference in _CHOICE:
        return _CHOICE[preference]
    found = "CPU"
    prefs = cycles_preferences()
    if prefs is not None:
        original = device_state(prefs)
        for backend in _BACKENDS:
            try:
                prefs.compute_device_type = backend
            except TypeError:
                continue
            with blender_quiet():  # bpy 5.0 prints each GPU library it does not find
                prefs.refresh_devices() if hasattr(prefs, "refresh_devices") else prefs.get_devices()
            gpus = [d for d in prefs.devices if d.type != "CPU"]
            if gpus:
                for d in prefs.devices:
                    d.use = d.type != "CPU"
                found = "GPU"
                _CHOICE["backend"] = backend  # OptiX also brings a denoiser (cycles.photoreal_sampling)
                break
        if found == "CPU":
            set_device_state(prefs, original)
    if preference == "gpu" and found != "GPU":
        raise RuntimeError("render.device = 'gpu' but Blender finds no GPU (OptiX, CUDA, HIP, Metal, oneAPI)")
    _CHOICE[preference] = found
    return found


def gpu_backend() -> str | None:
    """The backend of the GPU ``pick_device`` found ('OPTIX', 'CUDA', ...), None before or without one."""
    return _CHOICE.get("backend")


def forget_device_choice() -> None:
    """Make the next ``pick_device`` look again (after the preferences were put back)."""
    _CHOICE.clear()


def denoiser_available() -> bool:
    """Whether this Blender build has OpenImageDenoise (some distribution builds lack it)."""
    try:
        import _cycles
    except ImportError:
        return False
    return bool(getattr(_cycles, "with_openimagedenoise", False))
