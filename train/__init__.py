"""ViTA-Seg amodal segmentation trainer: models, data, training, evaluation and inference.

Reads exported datasets only (this project's COCO export, COCOA-cls, KINS 2020, UOAIS-style);
never imports Blender.
"""
