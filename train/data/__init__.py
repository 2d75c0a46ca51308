"""Datasets: annotation readers, crops, augmentations and the toy amodal set."""

from .augment import AugmentSpec
from .crop import CropSpec, crop_box, crop_resize, make_input, paste_back
from .dataset import CropDataset, finish_batch, read_rgb
from .formats import FORMATS, AmodalSet, ImageInfo, Instance, detect_format, load_annotations, resolve_split

__all__ = [
    "FORMATS",
    "AmodalSet",
    "AugmentSpec",
    "CropDataset",
    "CropSpec",
    "ImageInfo",
    "Instance",
    "crop_box",
    "crop_resize",
    "detect_format",
    "finish_batch",
    "load_annotations",
    "make_input",
    "paste_back",
    "read_rgb",
    "resolve_split",
]
