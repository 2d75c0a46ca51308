import pytest
import torch

from train.models import MODELS, build_model


@pytest.mark.parametrize("name", ["vita_single", "vita_dual"])
def test_vitb_heads_at_224(name):
    torch.manual_seed(0)
    model = build_model(name).eval()
    assert model.encoder.pos_embed.shape == (1, 197, 768)
    feats = model.encoder(torch.randn(1, 4, 224, 224))
    assert feats.shape == (1, 768, 14, 14)
    with torch.no_grad():
        out = model(torch.randn(2, 4, 224, 224))
    assert out["amodal"].shape == (2, 1, 224, 224)
    if name == "vita_dual":
        assert out["occluded"].shape == (2, 1, 224, 224)
    else:
        assert "occluded" not in out


def test_paper_decoder_shapes_single():
    model = build_model("vita_single")
    x = torch.randn(1, 768, 14, 14)
    shapes = []
    for blk in model.decoder.blocks:
        x = blk(x)
        shapes.append(tuple(x.shape[1:]))
    assert shapes == [(512, 28, 28), (256, 56, 56), (128, 112, 112), (64, 224, 224)]
    assert model.decoder.amodal_head[0][0].out_channels == 32


def test_paper_decoder_shapes_dual():
    dec = build_model("vita_dual").decoder
    shared = dec.shared(torch.randn(1, 768, 14, 14))
    assert shared.shape == (1, 256, 56, 56)
    start = dec.occluded_branch[0](shared)
    assert start.shape == (1, 128, 56, 56)
    occ = dec.occluded_branch(shared)
    assert occ.shape == (1, 32, 224, 224)
    assert dec.amodal_head[0][0].in_channels == 64
    assert dec.occluded_head.in_channels == 32


@pytest.mark.parametrize("block", ["paper", "transposed", "bilinear"])
@pytest.mark.parametrize("head", ["single", "dual"])
def test_block_variants_and_other_sizes(block, head):
    model = build_model(f"vita_{head}_micro", img_size=64, block=block).eval()
    with torch.no_grad():
        out = model(torch.randn(2, 4, 64, 64))
        wider = model(torch.randn(1, 4, 96, 96))  # pos_embed interpolated on the fly
    assert out["amodal"].shape == (2, 1, 64, 64)
    assert wider["amodal"].shape == (1, 1, 96, 96)


def test_registry_names_and_errors():
    assert {"vita_single", "vita_dual"} <= set(MODELS)
    with pytest.raises(KeyError, match="vita_triple"):
        build_model("vita_triple")
    with pytest.raises(ValueError, match="multiple of the patch size"):
        build_model("vita_dual_micro", img_size=64)(torch.randn(1, 4, 60, 60))


def test_timm_module_names():
    keys = set(build_model("vita_dual_micro").encoder.state_dict())
    for k in ["cls_token", "pos_embed", "patch_embed.proj.weight", "blocks.0.norm1.weight", "blocks.0.attn.qkv.bias",
              "blocks.0.attn.proj.weight", "blocks.0.norm2.bias", "blocks.0.mlp.fc1.weight", "blocks.0.mlp.fc2.bias", "norm.weight"]:
        assert k in keys
    norm = build_model("vita_dual_micro").encoder.blocks[0].norm1
    assert norm.eps == 1e-6
