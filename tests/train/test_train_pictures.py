"""Pictures the trainer reads (``train.data.picture``): 16-bit greyscale is scaled to 8 bits, not
clipped; a mode with no 8-bit scale and a picture over the size limit are refused naming the
file (issue 35)."""

import json
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from support import one_error_line

from pipeline.core.base.runner import run
from train import evaluate, predict
from train.data import read_rgb
from train.data.picture import MAX_PIXELS, MAX_SIDE


def png_header_only(path, width, height):
    """A PNG whose header says ``width`` x ``height`` (8-bit grey) and holds no pixels: enough
    for Pillow to open it and refuse or accept it by size, as a real one of that size."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))


def test_16_bit_grey_is_scaled_not_clipped(tmp_path):
    grey16 = (np.arange(64 * 48, dtype=np.int64).reshape(48, 64) * 21 % 65536).astype(np.uint16)
    want = np.round(grey16 / 257.0).astype(np.uint8)
    for mode in ("I;16", "I;16B"):
        path = tmp_path / f"{mode.replace(';', '_')}.tif"
        order = ">u2" if mode == "I;16B" else "<u2"
        Image.frombytes(mode, (64, 48), grey16.astype(order).tobytes()).save(path)
        assert Image.open(path).mode == mode
        got = read_rgb(path)
        assert got.shape == (48, 64, 3) and got.dtype == np.uint8
        assert (got == want[:, :, None]).all(), mode
    Image.fromarray(grey16).save(tmp_path / "g.png")
    assert Image.open(tmp_path / "g.png").mode == "I;16"
    assert (read_rgb(tmp_path / "g.png") == want[:, :, None]).all()
    assert read_rgb(tmp_path / "g.png").max() == want.max() > 200  # clipped it would be 255 nearly everywhere


@pytest.mark.parametrize("mode", ["L", "LA", "P", "RGBA", "CMYK", "1"])
def test_8_bit_modes_read_as_pillow_converts_them(mode, tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (16, 24, 3), dtype=np.uint8)
    im = Image.fromarray(rgb).convert(mode)
    path = tmp_path / ("x.tif" if mode == "CMYK" else "x.png")
    im.save(path)
    assert (read_rgb(path) == np.asarray(Image.open(path).convert("RGB"))).all()


@pytest.mark.parametrize("array, says", [
    (np.full((8, 8), 70000, np.int32), "a 32-bit integer picture (mode I)"),
    (np.full((8, 8), 0.5, np.float32), "a floating-point picture (mode F)"),
])
def test_a_mode_without_an_8_bit_scale_is_refused_naming_the_file(array, says, tmp_path):
    from train.errors import InputError

    path = tmp_path / "x.tif"
    Image.fromarray(array).save(path)
    with pytest.raises(InputError, match="no defined 8-bit scale") as err:
        read_rgb(path)
    assert str(path) in str(err.value) and says in str(err.value)


def test_predict_on_a_16_bit_frame_equals_predict_on_its_8_bit_copy(micro_checkpoint, tiny_copy, tmp_path):
    val = json.loads((tiny_copy / "annotations" / "val.json").read_text())
    results = {}
    for depth in (8, 16):
        for im in val["images"]:
            grey8 = np.asarray(Image.open(tiny_copy / im["file_name"]).convert("L"))
            pic = Image.fromarray(grey8) if depth == 8 else Image.fromarray(grey8.astype(np.uint16) * 257)
            pic.save(tiny_copy / im["file_name"])
        out = tmp_path / f"p{depth}.json"
        assert run(predict.main, ["--checkpoint", str(micro_checkpoint), "--data", str(tiny_copy), "--device", "cpu",
                                  "--out", str(out)]) == 0
        results[depth] = json.loads(out.read_text())
    assert Image.open(tiny_copy / val["images"][0]["file_name"]).mode == "I;16"
    assert results[16] == results[8]


@pytest.mark.parametrize("width, height", [(15000, 12000), (MAX_SIDE + 1, MAX_SIDE)])
def test_a_picture_over_the_size_limit_is_one_line_naming_it_and_its_size(width, height, micro_checkpoint, tiny_copy,
                                                                          tmp_path, capsys):
    assert width * height > MAX_PIXELS
    val = tiny_copy / "annotations" / "val.json"
    coco = json.loads(val.read_text())
    big = tiny_copy / coco["images"][0]["file_name"]
    png_header_only(big, width, height)  # its entry still says 64x64: the size limit is said first
    for main, args in ((predict.main, ["--out", str(tmp_path / "p.json")]), (evaluate.main, [])):
        code = run(main, ["--checkpoint", str(micro_checkpoint), "--data", str(tiny_copy), "--device", "cpu", *args])
        err = capsys.readouterr().err
        assert code == 2, err[-2000:]
        line = one_error_line(err)
        assert f"image {big} is {width}x{height} pixels, above the trainer's limit" in line
        assert "DecompressionBomb" not in line
    assert not (tmp_path / "p.json").exists()


def test_the_toy_set_refuses_a_size_the_trainer_would_not_read(tmp_path, capsys):
    from train.data import toy

    assert run(toy.main, ["--out", str(tmp_path / "t"), "--size", str(MAX_SIDE + 16)]) == 2
    assert f"--size: expected at most {MAX_SIDE}" in one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "t").exists()


def test_a_depth_picture_over_the_size_limit_is_named_not_a_traceback(tmp_path):
    from train.data.formats import ImageInfo, check_depth_files
    from train.errors import InputError

    png_header_only(tmp_path / "d.png", 15000, 12000)
    info = ImageInfo(1, tmp_path / "rgb.png", 12000, 15000, depth_path=tmp_path / "d.png", depth_scale_mm=0.1)
    with pytest.raises(InputError) as err:
        check_depth_files([info], "ideal", "amodal_studio", "val.json", "--depth")
    assert f"depth image {tmp_path / 'd.png'} is 15000x12000 pixels, above the trainer's limit" in str(err.value)


@pytest.mark.parametrize("width, height", [(100000, 100000), (MAX_SIDE + 1, MAX_SIDE)])
def test_an_image_entry_stating_an_impossible_size_is_refused_before_masks_are_decoded(width, height, micro_checkpoint,
                                                                                       tiny_copy, tmp_path, capsys):
    val = tiny_copy / "annotations" / "val.json"
    coco = json.loads(val.read_text())
    coco["images"][0].update(width=width, height=height)
    val.write_text(json.dumps(coco))
    dets = tmp_path / "dets.json"
    dets.write_text(json.dumps([{"image_id": coco["images"][1]["id"], "segmentation": [[1, 1, 9, 1, 9, 9]]}]))
    for main, args in ((evaluate.main, ["--data", str(tiny_copy)]),
                       (predict.main, ["--data", str(tiny_copy), "--out", str(tmp_path / "p.json")]),
                       (predict.main, ["--ann", str(val), "--images", str(tiny_copy), "--visible", str(dets),
                                       "--out", str(tmp_path / "p.json")])):
        code = run(main, ["--checkpoint", str(micro_checkpoint), "--device", "cpu", *args])
        line = one_error_line(capsys.readouterr().err)
        assert code == 2 and f"the entry says {width}x{height} pixels; an image is 1x1 to 67.1 megapixels" in line
        assert str(val) in line
    assert not (tmp_path / "p.json").exists()


def test_an_image_entry_without_pixels_is_refused_by_the_annotation_reader(tiny_copy):
    from train.data import load_annotations
    from train.errors import InputError

    val = tiny_copy / "annotations" / "val.json"
    coco = json.loads(val.read_text())
    coco["images"][0].update(width=0)
    val.write_text(json.dumps(coco))
    with pytest.raises(InputError, match=f"image {coco['images'][0]['id']}: the entry says 0x64 pixels"):
        load_annotations(val, tiny_copy)
