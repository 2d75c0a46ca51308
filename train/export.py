"""Export a trained ViTA-Seg model to ONNX, with its pre-processing contract in the metadata.

    python -m train.export --checkpoint runs/toy/last.pt --out runs/toy/model.onnx
    python -m train.export --checkpoint runs/a/last.pt --out model.onnx --int8 model.int8.onnx

The graph takes ``input``: (N, 4, S, S) float32, NCHW, N dynamic (N, 6, S, S for an RGB-D model:
relative depth and its validity after the mask, ``input_channels`` in the contract), and returns probabilities
(the sigmoid is inside the graph): ``amodal`` (N, 1, S, S) and, for the dual head,
``occluded`` (N, 1, S, S). Everything a caller needs to build the input and use the output
(channel order, normalisation, the crop convention, paste-back and threshold) is written
into the model's ``metadata_props`` (``amodal_studio.contract`` holds it as one JSON object;
the same values are also stored one key each for viewers such as Netron), so a robot stack
can run the file without this repository: see docs/train.md, "Exported models".

The file is written atomically (a temporary file in the same folder, then a rename) and only
after ONNX Runtime reproduced PyTorch's probabilities on a test batch (``--no-verify`` skips it).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pipeline.core.base.fileio import atomic_write, sha256_file
from pipeline.core.base.runner import ArgumentParser, Failed, check_output_file, command

from .cli import check_model_files
from .contract import CONTRACT_KEY, CONTRACT_VERSION, contract, flat_metadata, output_names, read_contract  # noqa: F401
from .data.crop import IMAGENET_MEAN, IMAGENET_STD
from .errors import InputError
from .models import VitaSeg
from .predictor import OrtBackend, load_trained_model

VERIFY_TOLERANCE = 1e-4
DEFAULT_OPSET = 18


def supported_opsets() -> tuple[int, int]:
    """The opsets the installed exporter writes: (lowest, highest).

    ``torch.onnx.export(dynamo=True)`` builds the graph at its torchlib opset and converts it
    with onnxscript's version converter, whose supported range this is (an opset below it
    comes out as the torchlib opset, one above it as a graph ONNX Runtime refuses), capped at
    what the installed ``onnx`` knows.
    """
    import onnx

    try:
        from onnxscript.version_converter import _version_converter as vc

        low, high = vc.SUPPORTED_MIN_ONNX_OPSET, vc.SUPPORTED_MAX_ONNX_OPSET
    except (ImportError, AttributeError):  # another onnxscript: the exporter's own opset only
        from torch.onnx._internal.exporter import _constants

        low = high = _constants.TORCHLIB_OPSET
    return low, min(high, onnx.defs.onnx_opset_version())


def written_opset(path: str | Path) -> int:
    """The default-domain opset an ONNX file declares (reads the header, not the weights)."""
    import onnx

    proto = onnx.load(str(path), load_external_data=False)
    return next((o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")), 0)


class ProbabilityHead(nn.Module):
    """Wrap a ``VitaSeg`` so it returns probabilities as a tuple (amodal[, occluded])."""

    def __init__(self, model: VitaSeg):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor):
        out = self.model(x)
        if "occluded" in out:
            return torch.sigmoid(out["amodal"]), torch.sigmoid(out["occluded"])
        return (torch.sigmoid(out["amodal"]),)


def _save(proto, out: Path, metadata: dict[str, str]) -> None:
    """Write ``proto`` to ``out`` atomically (``pipeline.core.base.fileio``), its metadata replaced by ``metadata``."""
    del proto.metadata_props[:]
    for k, v in metadata.items():
        proto.metadata_props.add(key=k, value=v)
    atomic_write(str(out), proto.SerializeToString())


@contextlib.contextmanager
def _quiet():
    """Silence the exporter's and the quantizer's advisory log lines and warnings."""
    loggers = [logging.getLogger(n) for n in ("", "torch.onnx", "torch.onnx._internal.exporter._registration")]
    levels = [lg.level for lg in loggers]
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, lv in zip(loggers, levels):
            lg.setLevel(lv)


def export_onnx(model: VitaSeg, out: str | Path, metadata: dict[str, str], opset: int = DEFAULT_OPSET) -> Path:
    """Write ``model`` (probabilities, dynamic batch) as one self-contained ONNX file, atomically."""
    out = Path(out)
    model = model.eval().cpu()
    size = model.encoder.spec.img_size
    wrapper = ProbabilityHead(model).eval()
    example = (torch.zeros(2, model.in_chans, size, size),)
    batch = torch.export.Dim("batch", min=1, max=4096)
    with _quiet():
        program = torch.onnx.export(
            wrapper, example, input_names=["input"], output_names=output_names(model),
            dynamic_shapes={"x": {0: batch}}, opset_version=opset, dynamo=True, verbose=False,
        )
    proto = program.model_proto
    wrote = next((o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")), 0)
    if wrote != opset:  # the converter gave up and kept its own opset: say so, write nothing
        raise Failed(f"the exporter could not write opset {opset} (it made opset {wrote}); {out} not written")
    for name in ["input", *output_names(model)]:
        vi = next(v for v in [*proto.graph.input, *proto.graph.output] if v.name == name)
        vi.type.tensor_type.shape.dim[0].dim_param = "N"
    proto.doc_string = "ViTA-Seg amodal mask predictor exported by Amodal Studio (train.export)"
    _save(proto, out, metadata)
    return out


def verify(model: VitaSeg, onnx_path: str | Path, inputs: torch.Tensor) -> float:
    """Max |p_ort - p_torch| over all outputs and pixels of ``inputs`` (fp32, CPU)."""
    with torch.no_grad():
        ref = ProbabilityHead(model.eval().cpu())(inputs)
    got = OrtBackend(onnx_path, optimize=False)(inputs.numpy())
    return max(float(np.abs(got[name] - r[:, 0].numpy()).max()) for name, r in zip(output_names(model), ref))


def test_batch(size: int, n: int = 3, seed: int = 0, channels: int = 4) -> torch.Tensor:
    """A deterministic crop-like batch: normalised noise images and blob-shaped {0,1} masks
    (and, for ``channels`` 6, relative depth in [-1, 1] valid on about 90 % of the pixels)."""
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(n, 3, size, size, generator=g)
    mean, std = torch.tensor(IMAGENET_MEAN)[:, None, None], torch.tensor(IMAGENET_STD)[:, None, None]
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
    radius = torch.rand(n, 1, 1, generator=g) * 0.6 + 0.2
    mask = ((xx**2 + yy**2)[None] < radius**2).float()
    parts = [(rgb - mean) / std, mask[:, None]]
    if channels > 4:
        valid = (torch.rand(n, 1, size, size, generator=g) < 0.9).float()
        parts += [(torch.rand(n, 1, size, size, generator=g) * 2 - 1) * valid, valid]
    return torch.cat(parts, dim=1)


def quantize_int8(src: str | Path, dst: str | Path) -> Path:
    """Dynamic int8 quantization of the model's MatMul / Gemm weights (the ViT's linear layers).

    Activations are quantized per batch at run time, so no calibration data is needed; the
    convolutions of the decoder stay fp32. The contract metadata is carried over. Atomic.
    """
    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    src, dst = Path(src), Path(dst)
    c = read_contract(src)
    with tempfile.TemporaryDirectory() as tmp:
        quantized = os.path.join(tmp, "int8.onnx")
        with _quiet():
            quantize_dynamic(str(src), quantized, weight_type=QuantType.QInt8, per_channel=True,
                             op_types_to_quantize=["MatMul", "Gemm"])
        proto = onnx.load(quantized)
    c = {**c, "precision": "int8 dynamic (MatMul/Gemm weights per channel, activations per batch)"}
    _save(proto, dst, flat_metadata(c))
    return dst


def main(argv=None) -> Path:
    p = ArgumentParser(prog="python -m train.export", description=__doc__.split("\n\n")[0])
    low, high = supported_opsets()
    p.add_argument("--checkpoint", required=True, help="trainer checkpoint (.pt)")
    p.add_argument("--out", required=True, help="ONNX file to write")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET,
                   help=f"ONNX opset, {low}..{high} with the installed exporter (default {DEFAULT_OPSET})")
    p.add_argument("--int8", metavar="PATH", help="also write a dynamically int8-quantized copy here")
    p.add_argument("--no-verify", action="store_true", help="skip the ONNX Runtime vs PyTorch check")
    p.add_argument("--force", action="store_true",
                   help="write --out / --int8 even over the checkpoint, another checkpoint, a COCO file or a dataset's file")
    a = p.parse_args(argv)
    inputs = [("--checkpoint", a.checkpoint)]
    ckpt_path, out = Path(a.checkpoint), Path(check_output_file(a.out, "--out", inputs=inputs, force=a.force))
    if not low <= a.opset <= high:
        raise InputError(f"--opset {a.opset}: the installed exporter writes opsets {low}..{high}")
    if a.int8 is not None:
        check_output_file(a.int8, "--int8", inputs=inputs, force=a.force)
        if os.path.realpath(a.int8) == os.path.realpath(out) or (
                os.path.exists(a.int8) and out.exists() and os.path.samefile(a.int8, out)):
            raise InputError(f"--int8 {a.int8}: is the --out file; give the int8 copy its own name "
                             f"such as {out.with_suffix('.int8.onnx')}")
    check_model_files(ckpt_path)
    model, info = load_trained_model(ckpt_path)  # refuses a damaged, foreign or non-finite checkpoint
    source = {"checkpoint": str(ckpt_path), "sha256": sha256_file(str(ckpt_path)), "step": info["step"]}
    meta = flat_metadata(contract(info["model_name"], model, info["crop"], info["crop_on"], source, info["depth"]))
    print(f"exporting {info['model_name']} ({model.head} head, {info['crop'].size}x{info['crop'].size} crops"
          f"{', RGB-D (' + info['depth'] + ' depth)' if info['depth'] != 'none' else ''}) "
          f"from {ckpt_path}", file=sys.stderr, flush=True)
    if a.no_verify:
        export_onnx(model, out, meta, a.opset)
    else:
        # Verified before it takes the name: a temporary folder beside ``out``, so the rename is atomic.
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=f".{out.name}.", dir=out.parent) as tmp:
            staging = Path(tmp) / out.name
            export_onnx(model, staging, meta, a.opset)
            diff = verify(model, staging, test_batch(info["crop"].size, channels=model.in_chans))
            if not diff < VERIFY_TOLERANCE:
                raise Failed(f"ONNX Runtime differs from PyTorch by {diff:.3g} (> {VERIFY_TOLERANCE}) on the "
                             f"test batch; {out} not written")
            os.replace(staging, out)
        print(f"verified: max |p_onnxruntime - p_torch| = {diff:.2e} on a test batch", file=sys.stderr)
    print(f"wrote {out} (ONNX opset {written_opset(out)}, {out.stat().st_size / 1e6:.1f} MB)")
    if a.int8:
        quantize_int8(out, a.int8)
        print(f"wrote {a.int8} (ONNX opset {written_opset(a.int8)}, {Path(a.int8).stat().st_size / 1e6:.1f} MB, "
              f"int8 dynamic)")
    return out


cli = command(main, what="exporting")


if __name__ == "__main__":
    raise SystemExit(cli())
