import torch

from train.models import ViTEncoder, ViTSpec, interpolate_pos_embed, load_encoder_weights


def mae_state_dict(dim=32, depth=2, grid=14, patch=16):
    """A state dict with MAE's key names and shapes (3-channel patch embed) at a small width."""
    g = torch.Generator().manual_seed(0)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    sd = {"cls_token": r(1, 1, dim), "pos_embed": r(1, 1 + grid * grid, dim),
          "patch_embed.proj.weight": r(dim, 3, patch, patch), "patch_embed.proj.bias": r(dim),
          "norm.weight": r(dim), "norm.bias": r(dim)}
    for i in range(depth):
        p = f"blocks.{i}."
        sd.update({p + "norm1.weight": r(dim), p + "norm1.bias": r(dim),
                   p + "attn.qkv.weight": r(3 * dim, dim), p + "attn.qkv.bias": r(3 * dim),
                   p + "attn.proj.weight": r(dim, dim), p + "attn.proj.bias": r(dim),
                   p + "norm2.weight": r(dim), p + "norm2.bias": r(dim),
                   p + "mlp.fc1.weight": r(4 * dim, dim), p + "mlp.fc1.bias": r(4 * dim),
                   p + "mlp.fc2.weight": r(dim, 4 * dim), p + "mlp.fc2.bias": r(dim)})
    return sd


def test_mae_checkpoint_loads_with_rgb_mean_fourth_channel(tmp_path):
    sd = mae_state_dict()
    path = tmp_path / "mae_pretrain_vit_small_test.pth"
    torch.save({"model": sd}, path)
    enc = ViTEncoder(ViTSpec(embed_dim=32, depth=2, num_heads=2, img_size=224))
    report = load_encoder_weights(enc, path)
    assert report.missing == []
    assert report.unexpected == [] and report.mismatched == []
    w = enc.patch_embed.proj.weight.detach()
    assert w.shape == (32, 4, 16, 16)
    assert torch.equal(w[:, :3], sd["patch_embed.proj.weight"])
    assert torch.allclose(w[:, 3], sd["patch_embed.proj.weight"].mean(dim=1))
    assert torch.equal(enc.blocks[1].attn.qkv.weight.detach(), sd["blocks.1.attn.qkv.weight"])
    assert torch.equal(enc.pos_embed.detach(), sd["pos_embed"])


def test_timm_state_dict_with_head_and_other_grid(tmp_path):
    sd = mae_state_dict()
    sd["head.weight"], sd["head.bias"] = torch.zeros(1000, 32), torch.zeros(1000)
    sd["extra.thing"] = torch.zeros(3)
    del sd["norm.bias"]
    path = tmp_path / "timm.pth"
    torch.save(sd, path)
    enc = ViTEncoder(ViTSpec(embed_dim=32, depth=2, num_heads=2, img_size=64))
    report = load_encoder_weights(enc, path)
    assert report.missing == ["norm.bias"]
    assert report.unexpected == ["extra.thing"]  # head.* is expected in timm files and ignored
    assert "pos_embed" in report.adapted
    assert enc.pos_embed.shape == (1, 17, 32)
    assert torch.equal(enc.pos_embed[0, 0].detach(), sd["pos_embed"][0, 0])


def test_pos_embed_interpolation_is_identity_on_same_grid_and_bicubic_otherwise():
    pe = torch.randn(1, 1 + 16, 8)
    assert interpolate_pos_embed(pe, (4, 4)) is pe
    constant = torch.ones(1, 1 + 16, 8)
    assert torch.allclose(interpolate_pos_embed(constant, (7, 7)), torch.ones(1, 50, 8), atol=1e-5)
