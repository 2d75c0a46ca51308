"""The cached training input path against a plain reference: full-image decode, Pillow crop
and resize, numpy colour jitter, ImageNet normalisation (the path as first written)."""

import numpy as np
import pytest
import torch
from PIL import Image
from pycocotools import mask as mask_utils

from train.data import AugmentSpec, CropDataset, CropSpec, finish_batch, load_annotations, resolve_split
from train.data.augment import morph
from train.data.crop import crop_box, nearest_index
from train.sampler import sample_seed

MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)


def pil_crop(array, box, size, nearest):
    x0, y0, x1, y1 = box
    part = array[y0:y1, x0:x1]
    if part.dtype == bool:
        img = Image.fromarray(part.astype(np.uint8) * 255).resize((size, size), Image.NEAREST)
        return np.asarray(img) > 127
    return np.asarray(Image.fromarray(np.ascontiguousarray(part)).resize((size, size), Image.BILINEAR))


def reference_item(data, index, crop, aug, seed):
    """The sample drawn the straightforward way, with the same random draws in the same order."""
    inst = data.instances[index]
    info = data.images[inst.image_id]
    rgb = np.asarray(Image.open(info.path).convert("RGB"))
    amodal = mask_utils.decode(inst.amodal).astype(bool)
    visible = mask_utils.decode(inst.visible).astype(bool)
    rng = np.random.default_rng(seed) if seed is not None else None
    bbox = inst.visible_bbox
    if rng is not None and aug.box_jitter > 0:
        x, y, w, h = bbox
        dx, dy, sw, sh = rng.uniform(-aug.box_jitter, aug.box_jitter, size=4)
        nw, nh = max(1.0, w * (1 + sw)), max(1.0, h * (1 + sh))
        bbox = (x + dx * w + (w - nw) / 2, y + dy * h + (h - nh) / 2, nw, nh)
    box = crop_box(bbox, crop, info.height, info.width)
    s = crop.size
    rgb_c, vis_c, amo_c = pil_crop(rgb, box, s, False), pil_crop(visible, box, s, True), pil_crop(amodal, box, s, True)
    vis_in = vis_c
    if rng is not None:
        if rng.random() < aug.hflip:
            rgb_c, vis_c, amo_c = rgb_c[:, ::-1], vis_c[:, ::-1], amo_c[:, ::-1]
        b, c, sat = rng.uniform(1 - aug.color_jitter, 1 + aug.color_jitter, size=3)
        x = rgb_c.astype(np.float32) * np.float32(b)
        x = (x - x.mean()) * np.float32(c) + x.mean()
        grey = x.mean(axis=2, keepdims=True)
        rgb_c = np.clip((x - grey) * np.float32(sat) + grey, 0, 255).astype(np.uint8)
        vis_in = vis_c
        if rng.random() < aug.mask_morph:
            radius = int(rng.integers(1, aug.mask_morph_max + 1))
            changed = morph(vis_c, radius, dilate=bool(rng.random() < 0.5))
            vis_in = changed if changed.any() else vis_c
    x = (rgb_c.astype(np.float32) / 255.0 - MEAN) / STD
    inp = np.concatenate([x.transpose(2, 0, 1), vis_in[None].astype(np.float32)])
    return inp, amo_c, vis_c, box


@pytest.mark.parametrize("augment", [False, True])
def test_cached_raw_path_matches_the_reference(tiny_root, augment):
    ann, root = resolve_split(tiny_root, "train")
    data = load_annotations(ann, root)
    crop = CropSpec(32)
    aug = AugmentSpec(box_jitter=0.1, mask_morph=0.7, color_jitter=0.3)
    ds = CropDataset(data, crop, aug if augment else None, raw=True, cache_mb=64)
    n = min(len(ds), 24)
    for rnd in range(2):  # the second round is served from the caches
        keys = [(i, sample_seed(0, rnd, i)) if augment else i for i in range(n)]
        batch = finish_batch(torch.utils.data.default_collate([ds[k] for k in keys]), torch.device("cpu"))
        for j, key in enumerate(keys):
            idx, seed = (key if augment else (key, None))
            inp, amo, vis, box = reference_item(data, idx, crop, aug, seed)
            assert tuple(batch["box"][j].tolist()) == box
            assert np.array_equal(batch["amodal"][j, 0].numpy() > 0.5, amo)
            assert np.array_equal(batch["visible"][j, 0].numpy() > 0.5, vis)
            assert np.array_equal(batch["occluded"][j, 0].numpy() > 0.5, amo & ~vis)
            assert np.array_equal(batch["input"][j, 3].numpy(), inp[3])
            # Colour jitter: float32 means summed in another order may round one grey level apart.
            diff = np.abs(batch["input"][j, :3].numpy() - inp[:3])
            assert diff.max() <= 1.01 / 255 / 0.224 and (diff < 1e-5).mean() > 0.99
    assert ds._images.hits > 0 and ds._masks.hits >= n


def test_unraw_item_equals_finished_raw_item(tiny_root):
    data = load_annotations(*resolve_split(tiny_root, "train"))
    crop, aug = CropSpec(32), AugmentSpec()
    a = CropDataset(data, crop, aug)[(1, 5)]
    b = finish_batch({k: v[None] for k, v in CropDataset(data, crop, aug, raw=True)[(1, 5)].items()}, torch.device("cpu"))
    for k in ("input", "amodal", "visible", "occluded"):
        assert torch.equal(a[k], b[k][0])


def test_image_cache_stays_within_its_budget(tiny_root):
    data = load_annotations(*resolve_split(tiny_root, "train"))
    one_image = 64 * 64 * 3
    ds = CropDataset(data, CropSpec(32), raw=True, cache_mb=0)
    ds._images.max_bytes = 2 * one_image  # two 64x64 images
    for i in range(len(ds)):
        ds[i]
        assert ds._images.bytes <= 2 * one_image and len(ds._images.items) <= 2


def test_nearest_index_is_pillows_nearest():
    rng = np.random.default_rng(0)
    for _ in range(300):
        n, size = int(rng.integers(1, 500)), int(rng.choice([16, 32, 64, 96, 224, 256]))
        ids = np.asarray(Image.fromarray(np.arange(n, dtype=np.int32)[None].repeat(2, 0)).resize((size, 2), Image.NEAREST))[0]
        assert np.array_equal(nearest_index(n, size), ids), (n, size)


def test_separable_morph_equals_the_square_window():
    rng = np.random.default_rng(1)
    for _ in range(100):
        m = rng.random(tuple(rng.integers(1, 40, 2))) > 0.6
        r, dilate = int(rng.integers(1, 4)), bool(rng.random() < 0.5)
        src = np.pad(m if dilate else ~m, r)
        win = np.zeros_like(m)
        for dy in range(2 * r + 1):
            for dx in range(2 * r + 1):
                win |= src[dy:dy + m.shape[0], dx:dx + m.shape[1]]
        assert np.array_equal(morph(m, r, dilate), win if dilate else ~win)
