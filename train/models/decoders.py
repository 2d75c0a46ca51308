"""ViTA-Seg decoders: the single-head and dual-head up-sampling stacks.

The paper's block (default, ``"paper"``) up-samples with a stride-2 transposed convolution and
then applies conv3x3 + BN + ReLU. The public code uses two variants, offered as options:
``"transposed"`` (transposed convolution, then two conv3x3-BN-ReLU; its single head) and
``"bilinear"`` (two conv3x3-BN-ReLU, then bilinear x2 up-sampling; its dual head).
All decoders return logits; the sigmoid lives in the loss and in the predictor.
"""

from __future__ import annotations

import torch
from torch import nn

BLOCK_KINDS = ("paper", "transposed", "bilinear")


def conv_bn_relu(c_in: int, c_out: int) -> nn.Sequential:
    """conv3x3 (no bias) + BatchNorm + ReLU, same spatial size."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)
    )


def up_block(c_in: int, c_out: int, kind: str) -> nn.Sequential:
    """One decoder block that doubles the spatial size: (B, c_in, h, w) -> (B, c_out, 2h, 2w)."""
    if kind == "paper":
        return nn.Sequential(nn.ConvTranspose2d(c_in, c_out, 2, stride=2), conv_bn_relu(c_out, c_out))
    if kind == "transposed":
        return nn.Sequential(
            nn.ConvTranspose2d(c_in, c_out, 2, stride=2),
            conv_bn_relu(c_out, c_out),
            conv_bn_relu(c_out, c_out),
        )
    if kind == "bilinear":
        return nn.Sequential(
            conv_bn_relu(c_in, c_out),
            conv_bn_relu(c_out, c_out),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
        )
    raise ValueError(f"unknown decoder block {kind!r}; choose one of {BLOCK_KINDS}")


def scaled(channels: tuple[int, ...], scale: float) -> list[int]:
    """Channel widths multiplied by ``scale``, at least 4 each."""
    return [max(4, int(round(c * scale))) for c in channels]


class SingleHeadDecoder(nn.Module):
    """Paper's single head: 4 up blocks, then conv 64->32 and conv 32->1.

    At scale 1 and a 224 input: [768,14,14] -> [512,28,28] -> [256,56,56] -> [128,112,112]
    -> [64,224,224] -> [32,224,224] -> [1,224,224].

    Args:
        in_dim: encoder width.
        block: block kind, one of ``BLOCK_KINDS``.
        scale: channel multiplier for smaller (CPU) models.
    """

    def __init__(self, in_dim: int, block: str = "paper", scale: float = 1.0):
        super().__init__()
        c = scaled((512, 256, 128, 64, 32), scale)
        widths = [in_dim] + c[:4]
        self.blocks = nn.Sequential(*(up_block(a, b, block) for a, b in zip(widths, widths[1:])))
        self.amodal_head = nn.Sequential(conv_bn_relu(c[3], c[4]), nn.Conv2d(c[4], 1, 1))

    def forward(self, feats: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, in_dim, h, w) -> {"amodal": (B, 1, 16h, 16w) logits}."""
        return {"amodal": self.amodal_head(self.blocks(feats))}


class DualHeadDecoder(nn.Module):
    """Paper's dual head: 2 shared blocks, then an amodal and an occluded branch.

    At scale 1 and a 224 input: shared [768,14,14] -> [512,28,28] -> [256,56,56]; each branch
    maps to [128,56,56] and runs 2 blocks -> [64,112,112] -> [32,224,224]. The occluded
    branch's 32 channels are concatenated to the amodal branch's: amodal head conv 64->32->1,
    occluded head conv 32->1. Its arguments are :class:`SingleHeadDecoder`'s.
    """

    def __init__(self, in_dim: int, block: str = "paper", scale: float = 1.0):
        super().__init__()
        c512, c256, c128, c64, c32 = scaled((512, 256, 128, 64, 32), scale)
        self.shared = nn.Sequential(up_block(in_dim, c512, block), up_block(c512, c256, block))

        def branch() -> nn.Sequential:
            return nn.Sequential(
                conv_bn_relu(c256, c128), up_block(c128, c64, block), up_block(c64, c32, block)
            )

        self.amodal_branch = branch()
        self.occluded_branch = branch()
        self.amodal_head = nn.Sequential(conv_bn_relu(2 * c32, c32), nn.Conv2d(c32, 1, 1))
        self.occluded_head = nn.Conv2d(c32, 1, 1)

    def forward(self, feats: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, in_dim, h, w) -> {"amodal", "occluded"}: (B, 1, 16h, 16w) logits each."""
        shared = self.shared(feats)
        occ = self.occluded_branch(shared)
        amodal = self.amodal_branch(shared)
        return {
            "amodal": self.amodal_head(torch.cat([amodal, occ], dim=1)),
            "occluded": self.occluded_head(occ),
        }
