"""The bpy-free core, one sub-package per stage of the data flow.

The stages, in the order data moves through them; a stage imports only from itself and the
stages above it in this list, never from one below (``tests/core/test_layering.py``), and
none imports ``bpy`` or ``mathutils``:

1. ``base``: what every stage shares: the command runner's exit codes, strict JSON and atomic writes.
2. ``camera``: the pinhole camera with OpenCV distortion, and putting a lens's distortion on images.
3. ``config``: presets, depth-sensor profiles and calibration files, read strictly into one config.
4. ``scene``: scene planning: the object library, looks, labels, materials, poses, the per-image plan.
5. ``sensors``: from the render's passes to what a camera delivers: EXR passes, camera effects,
   ToF and active-stereo depth.
6. ``annotation``: masks, the occlusion rule, RLE and the annotation records.
7. ``targets``: occlusion targets: reaching a distribution of occlusion rates and reporting it.
8. ``folder``: the dataset folder: where each file lives, crash-safe writes, reading it back,
   its inputs' fingerprint and its lock.
9. ``checks``: the checker's judgements of a dataset folder, and its pictures.
10. ``formats``: converters into the folders public amodal, pose and segmentation code reads.
11. ``run``: run control: what a resumed render keeps, and Blender's console noise kept quiet.
"""
