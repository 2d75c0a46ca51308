"""ViTA-Seg models: ViT encoder, single/dual-head decoders, registry and weight loading."""

from .pretrained import LoadReport, load_encoder_weights, load_matching_weights
from .registry import MODELS, build_model
from .vit import ViTEncoder, ViTSpec, interpolate_pos_embed
from .vita import VitaSeg

__all__ = [
    "MODELS",
    "LoadReport",
    "ViTEncoder",
    "ViTSpec",
    "VitaSeg",
    "build_model",
    "interpolate_pos_embed",
    "load_encoder_weights",
    "load_matching_weights",
]
