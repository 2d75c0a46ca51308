"""Printed labels: square texels on the product, one design per model, real barcodes, and no
effect on anything but the looks."""

import dataclasses

import numpy as np
import pytest

from pipeline.core.config.config import FAMILIES, ObjectsConfig, SceneConfig
from pipeline.core.scene.assets import PRINTED_FAMILIES, build_library, print_surface
from pipeline.core.scene.labels import design_label, ean13_digits, ean13_modules
from pipeline.core.scene.materials import model_label
from pipeline.core.scene.sampling import sample_scene
from pipeline.core.scene.unwrap import texel_aspect

CFG = ObjectsConfig(families=FAMILIES, models_per_family=1)
TRAIN = {a.family: a for a in build_library(CFG, 0, "train")}
VAL = {a.family: a for a in build_library(CFG, 0, "val")}

# EAN-13 code tables as the GS1 specification prints them (not derived from one another).
L_CODES = ("0001101", "0011001", "0010011", "0111101", "0100011", "0110001", "0101111", "0111011", "0110111",
           "0001011")
G_CODES = ("0100111", "0110011", "0011011", "0100001", "0011101", "0111001", "0000101", "0010001", "0001001",
           "0010111")
R_CODES = ("1110010", "1100110", "1101100", "1000010", "1011100", "1001110", "1010000", "1000100", "1001000",
           "1110100")
FIRST_DIGIT = {"LLLLLL": 0, "LLGLGG": 1, "LLGGLG": 2, "LLGGGL": 3, "LGLLGG": 4, "LGGLLG": 5, "LGGGLL": 6,
               "LGLGLG": 7, "LGLGGL": 8, "LGGLGL": 9}


def decode_ean13(bits: str):
    """The 13 digits of 95 modules, or None when guards, codes or the check digit are wrong."""
    if len(bits) != 95 or bits[:3] != "101" or bits[45:50] != "01010" or bits[92:] != "101":
        return None
    digits, parity = [], ""
    for k in range(6):
        code = bits[3 + 7 * k: 10 + 7 * k]
        if code in L_CODES:
            digits.append(L_CODES.index(code))
            parity += "L"
        elif code in G_CODES:
            digits.append(G_CODES.index(code))
            parity += "G"
        else:
            return None
    for k in range(6):
        code = bits[50 + 7 * k: 57 + 7 * k]
        if code not in R_CODES:
            return None
        digits.append(R_CODES.index(code))
    if parity not in FIRST_DIGIT:
        return None
    d = [FIRST_DIGIT[parity]] + digits
    if sum(x * (3 if i % 2 else 1) for i, x in enumerate(d)) % 10:
        return None
    return "".join(map(str, d))


def find_barcodes(rgba: np.ndarray) -> set:
    """Every EAN-13 that some pixel row of an image decodes to (dark = luma below 128)."""
    dark = (rgba[..., :3].astype(float) @ [0.299, 0.587, 0.114]) < 128
    found = set()
    for row in dark:
        starts = np.flatnonzero(np.diff(row.astype(np.int8)) == 1) + 1
        for s in starts:
            run = np.argmax(~row[s:]) if (~row[s:]).any() else 0
            for m in {int(run)}:
                if m < 1 or s + 95 * m > len(row):
                    continue
                bits = "".join("1" if row[s + i * m + m // 2] else "0" for i in range(95))
                code = decode_ean13(bits)
                if code:
                    found.add(code)
    return found


@pytest.mark.parametrize("family", sorted(PRINTED_FAMILIES))
def test_print_wraps_without_stretching(family):
    """Each texel of the label covers a square patch of the printed surface, and the image has
    the unwrapped surface's aspect at the label's texels per metre."""
    asset = TRAIN[family]
    surface = print_surface(asset)
    label = model_label(asset)
    h, w = label.rgba.shape[:2]
    assert w / h == pytest.approx(surface.size_m[0] / surface.size_m[1], rel=2.0 / min(w, h))
    aspect, area = texel_aspect(asset.mesh, surface.uv, (w, h))
    centre = surface.uv.mean(1)
    printed = (centre[:, 1] > 0) & (centre[:, 1] < 1)
    if surface.kind == "box":  # a chamfer (a few mm) takes its face's edge squeezed: the main faces
        printed &= np.abs(asset.mesh.face_normals).max(1) > 0.999
    rim = printed & ~np.isfinite(aspect)  # a pouch's 1 mm rim takes its edge's colour (zero UV area)
    assert area[rim].sum() <= 0.02 * area[printed].sum()
    printed &= ~rim
    assert printed.sum() >= 10
    order = np.argsort(aspect[printed])
    weight = np.cumsum(area[printed][order]) / area[printed].sum()
    p95 = aspect[printed][order][np.searchsorted(weight, 0.95)]
    assert p95 <= 1.02 and aspect[printed].max() <= 1.05, (p95, aspect[printed].max())
    # Texel size: the printed area over the texels it covers is (1 / px_per_m)^2 on average.
    t = surface.uv[printed].astype(float) * (w, h)
    texels = 0.5 * np.abs(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])).sum()
    assert np.sqrt(area[printed].sum() / texels) == pytest.approx(1.0 / label.px_per_m, rel=0.03)


def test_train_and_val_designs_are_disjoint():
    seeds = {s: {a.print_seed for a in lib.values() if a.print_seed is not None} for s, lib in
             (("train", TRAIN), ("val", VAL))}
    assert len(seeds["train"]) == len(seeds["val"]) == len(PRINTED_FAMILIES)
    assert not seeds["train"] & seeds["val"]
    images = {split: [model_label(lib[f]).rgba for f in sorted(PRINTED_FAMILIES)]
              for split, lib in (("train", TRAIN), ("val", VAL))}
    digests = {split: {hash(im.tobytes()) for im in ims} for split, ims in images.items()}
    assert len(digests["train"]) == len(digests["val"]) == len(PRINTED_FAMILIES)
    assert not digests["train"] & digests["val"]
    # Not near-copies either: every val label differs from the train label of its family in most texels.
    for a, b in zip(images["train"], images["val"]):
        if a.shape == b.shape:
            assert (np.abs(a.astype(int) - b.astype(int)).max(-1) > 8).mean() > 0.5
    assert not {a.name for a in TRAIN.values()} & {a.name for a in VAL.values()}


def test_a_design_is_a_function_of_the_seed():
    asset = TRAIN["can"]
    surface = print_surface(asset)
    a = design_label(surface, "can", asset.print_seed)
    b = design_label(surface, "can", asset.print_seed)
    c = design_label(surface, "can", asset.print_seed + 1)
    assert a.rgba.tobytes() == b.rgba.tobytes() and (a.metallic, a.roughness) == (b.metallic, b.roughness)
    assert a.rgba.tobytes() != c.rgba.tobytes()


def test_ean13_modules_follow_the_standard():
    assert decode_ean13("".join("1" if b else "0" for b in ean13_modules("4006381333931"))) == "4006381333931"
    rng = np.random.default_rng(3)
    for _ in range(50):
        digits = ean13_digits(rng)
        bits = "".join("1" if b else "0" for b in ean13_modules(digits))
        assert decode_ean13(bits) == digits


@pytest.mark.parametrize("family", ["can", "jar", "box", "pouch"])
def test_every_label_carries_a_barcode_a_scanner_reads(family):
    """A row of the label image, thresholded, decodes to a valid EAN-13 (a real bar pattern,
    one texel per module), as a scanline reader would find it."""
    for lib in (TRAIN, VAL):
        assert find_barcodes(model_label(lib[family]).rgba)


def test_labels_take_no_draws_from_the_scene():
    cfg = SceneConfig()
    lib = build_library(cfg.objects, 0, "train")
    on = sample_scene(cfg, lib, 1, "train", 99)
    off = sample_scene(cfg.replace(objects={"labels": False}), lib, 1, "train", 99)
    assert (on.bin, on.camera, on.lighting) == (off.bin, off.camera, off.lighting)
    for a, b in zip(on.objects, off.objects):
        assert dataclasses.replace(a, material=None) == dataclasses.replace(b, material=None)
        assert b.material.label is None
        assert (a.material.label is not None) == (a.asset.family in PRINTED_FAMILIES)
        assert (a.material.kind, a.material.metallic, a.material.roughness) == \
               (b.material.kind, b.material.metallic, b.material.roughness)
    assert any(o.material.label is not None for o in on.objects)



def test_every_jar_gets_its_label_around_the_body_even_under_a_wider_lid():
    """Some jars have a lid wider than their body, and a body wall whose vertices lie only at its
    two ends: the label still goes around the widest wall its span reaches, the body's."""
    for seed in (1, 3, 6, 7):
        for split in ("train", "val"):
            objects = ObjectsConfig(families=("jar",))
            for jar in build_library(objects, seed, split):
                v, f = np.asarray(jar.mesh.vertices), np.asarray(jar.mesh.faces)
                lo, hi = jar.mesh.metadata["regions"]["label"]
                fz = v[f, 2]
                reach = f[(fz.max(1) > lo) & (fz.min(1) < hi)].ravel()
                r_body = np.hypot(v[reach, 0], v[reach, 1]).max()
                width = print_surface(jar).size_m[0] * jar.scale
                assert 2 * np.pi * r_body * 0.97 < width <= 2 * np.pi * r_body + 1e-4, jar.name
