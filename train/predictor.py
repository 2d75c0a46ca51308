"""Inference: RGB image + visible masks from any detector -> full-resolution amodal masks.

One ``Predictor`` API over three backends:

- ``TorchBackend`` (PyTorch eager, or ``torch.compile`` with ``compile=True``), from a trainer
  checkpoint: ``Predictor.from_checkpoint(path, backend="eager" | "compile")``;
- ``OrtBackend`` (ONNX Runtime), from a file ``python -m train.export`` wrote:
  ``Predictor.from_onnx(path)``; the crop convention comes from the file's metadata.

``Predictor.load(path)`` picks by file type. Each backend maps a float32 (N, 4, S, S) batch
of crops to probabilities; the predictor crops, batches, pastes back and thresholds the
same way for all of them, so they differ only by the network's arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.core.annotation.occlusion import mask_fields

from .checkpoint import load_checkpoint, load_model_weights
from .config import config_from_dict
from .contract import read_contract
from .data.crop import CROP_SIZE_RULE, CropSpec, crop_box, crop_resize, crop_size_ok, make_input, paste_back
from .data.depth import RGB_CHANNELS, crop_depth, input_channels, normalise_depth
from .data.rle import mask_bbox
from .device import autocast_for, resolve_device
from .errors import InputError
from .models import VitaSeg, build_model

BACKENDS = ("eager", "compile", "onnxruntime")


@dataclass
class Prediction:
    """Predictions for the K instances of one image.

    Attributes:
        amodal: (K, H, W) bool, amodal probability > 0.5.
        occluded: (K, H, W) bool; the dual head's occluded output > 0.5, or
            ``amodal & ~visible`` for a single head.
        scores: (K,) float, mean amodal probability inside the predicted mask.
        boxes: K clipped crop boxes ``(x0, y0, x1, y1)``.
        occluded_from_head: whether ``occluded`` is a dual head's own output.
        visible: (K, H, W) bool, the visible masks the prediction was made from.
    """

    amodal: np.ndarray
    occluded: np.ndarray
    scores: np.ndarray
    boxes: list[tuple[int, int, int, int]]
    occluded_from_head: bool = False
    visible: np.ndarray | None = None

    def annotations(self, image_id: int = 0, first_id: int = 1, category_ids=None) -> list[dict]:
        """The K instances as annotation records with the exporter's field names and RLE.

        ``segmentation`` / ``bbox`` / ``area`` are amodal (compressed RLE, string counts), then
        ``visible_mask`` / ``visible_bbox`` / ``visible_area``, ``occluded_mask`` /
        ``occluded_area``, ``occlude_rate`` = ``occluded_rate``, ``inmodal_seg`` /
        ``inmodal_bbox`` (COCOA-cls, UOAIS and KINS-COCO names, as in docs/dataset.md), and
        ``score``. ``COCO.loadRes`` reads a list of them.
        """
        out = []
        for k in range(len(self.amodal)):
            a = self.amodal[k]
            vis = self.visible[k] if self.visible is not None else np.zeros_like(a)
            out.append({
                "id": first_id + k, "image_id": image_id,
                "category_id": int(category_ids[k]) if category_ids is not None else 1, "iscrowd": 0,
                **mask_fields(a, vis, self.occluded[k]),
                "score": round(float(self.scores[k]), 6),
            })
        return out


def load_trained_model(path: str | Path) -> tuple[VitaSeg, dict]:
    """Rebuild the model a trainer checkpoint was trained with and load its weights.

    Returns:
        the model (eval mode, CPU) and ``{"model_name", "crop", "crop_on", "step", "depth",
        "input_channels"}`` (``depth``: the source it was trained on, ``none`` for RGB).

    Raises:
        FileNotFoundError: naming the path.
        ValueError: naming the path, when it is not a readable trainer checkpoint or its
            weights do not fit the model its config names.
    """
    path = Path(path)
    ckpt = load_checkpoint(path)  # names the path: missing, unreadable, foreign
    cfg = config_from_dict(ckpt["config"], f"{path} (stored config)")
    channels = input_channels(cfg.data.depth)
    if ckpt.get("input_channels", channels) != channels:  # a checkpoint from before it was recorded is RGB
        raise InputError(f"{path}: its input_channels {ckpt['input_channels']!r} disagree with its config's "
                         f"data.depth {cfg.data.depth!r} ({channels})")
    model = build_model(cfg.model.name, cfg.data.crop_size, cfg.model.block, in_chans=len(channels))
    load_model_weights(model, ckpt["model"], path)
    step = int(ckpt.get("state", {}).get("step", 0)) if isinstance(ckpt.get("state"), dict) else 0
    crop = CropSpec(cfg.data.crop_size, cfg.data.crop_pad, cfg.data.crop_enlarge)
    return model.eval(), {"model_name": cfg.model.name, "crop": crop, "crop_on": cfg.data.crop_on, "step": step,
                          "depth": cfg.data.depth, "input_channels": channels}


class TorchBackend:
    """PyTorch eager or compiled forward pass returning probabilities.

    Args:
        model: a ``VitaSeg`` model (put in eval mode here).
        device: where to run (``"auto"``: CUDA when present).
        amp: ``"auto"`` (bf16 on CUDA), ``"bf16"`` (also on CPU) or ``"off"``.
        compile: wrap the model in ``torch.compile`` (static shapes; the predictor pads the last
            batch to the batch size so one graph serves every call).
        compile_mode: ``torch.compile`` mode, e.g. ``"max-autotune"``.
        channels_last: run the convolutions in NHWC memory format (default: on for CPU).
    """

    def __init__(self, model: VitaSeg, device: str | torch.device = "auto", amp: str = "auto",
                 compile: bool = False, compile_mode: str | None = None, channels_last: bool | None = None):
        self.device = resolve_device(device) if isinstance(device, str) else device
        self.model = model.to(self.device).eval()
        self.amp = amp
        self.channels_last = self.device.type == "cpu" if channels_last is None else channels_last
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.compiled = compile
        self.fn = torch.compile(self.model, mode=compile_mode, dynamic=False) if compile else self.model
        self.has_occluded_head = model.has_occluded_head
        self.in_chans = model.in_chans
        self.name = "compile" if compile else "eager"

    @torch.inference_mode()
    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """(N, 4, S, S) -> {"amodal", ["occluded"]}: (N, S, S) float32 probabilities on the device."""
        x = x.to(self.device, non_blocking=True)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with autocast_for(self.device, self.amp):
            logits = self.fn(x)
        return {k: torch.sigmoid(v.float())[:, 0] for k, v in logits.items()}

    def __call__(self, x) -> dict[str, np.ndarray]:
        x = torch.as_tensor(x)
        return {k: v.cpu().numpy() for k, v in self.forward(x).items()}


def ort_providers(device: str = "auto") -> list[str]:
    """ONNX Runtime execution providers to ask for, best first, among those installed.

    ``"cpu"``: CPU only; ``"cuda"``: TensorRT, then CUDA (error if neither is installed);
    ``"auto"``: TensorRT / CUDA when installed, then CPU.
    """
    import onnxruntime as ort

    have = ort.get_available_providers()
    gpu = [p for p in ("TensorrtExecutionProvider", "CUDAExecutionProvider") if p in have]
    if device == "cpu":
        return ["CPUExecutionProvider"]
    if device == "cuda" and not gpu:
        raise InputError(f"no CUDA / TensorRT execution provider in this onnxruntime (has {', '.join(have)}); "
                         "install onnxruntime-gpu or use --device cpu")
    return gpu + ["CPUExecutionProvider"]


def preload_cuda_libraries() -> None:
    """Let ONNX Runtime's CUDA provider find the CUDA / cuDNN libraries PyTorch's wheels
    installed (onnxruntime-gpu >= 1.21 ``preload_dlls``); without them it falls back to the
    CPU with only a logged warning. Older versions find them through the loader path only."""
    import onnxruntime as ort

    if hasattr(ort, "preload_dlls"):
        try:
            ort.preload_dlls()
        except Exception:  # a missing library shows as the session's providers, checked by the caller
            pass


class OrtBackend:
    """ONNX Runtime session over a model ``train.export`` wrote.

    Args:
        path: the ``.onnx`` file.
        device: ``"auto"``, ``"cpu"`` or ``"cuda"`` (see ``ort_providers``).
        threads: intra-op threads (0: ONNX Runtime's default, one per physical core).
        optimize: apply all of ONNX Runtime's graph optimisations (fusions, layout changes).
        providers: explicit execution-provider list; overrides ``device``.
    """

    def __init__(self, path: str | Path, device: str = "auto", threads: int = 0, optimize: bool = True,
                 providers: list | None = None):
        import onnxruntime as ort

        self.path = Path(path)
        self.contract = read_contract(self.path)
        so = ort.SessionOptions()
        so.graph_optimization_level = (ort.GraphOptimizationLevel.ORT_ENABLE_ALL if optimize
                                       else ort.GraphOptimizationLevel.ORT_DISABLE_ALL)
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        providers = providers or ort_providers(device)
        if any(str(p[0] if isinstance(p, tuple) else p) != "CPUExecutionProvider" for p in providers):
            preload_cuda_libraries()
        try:
            self.session = ort.InferenceSession(str(self.path), so, providers=providers)
        except Exception as e:
            first = (str(e).strip().splitlines() or [""])[0][:200]
            raise InputError(f"{self.path}: ONNX Runtime cannot load it ({type(e).__name__}: {first})") from None
        self.providers = self.session.get_providers()  # those in use: a GPU provider that failed to load is absent
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.input_dtype = np.float16 if "float16" in inp.type else np.float32
        self.outputs = [o.name for o in self.session.get_outputs()]
        self.has_occluded_head = "occluded" in self.outputs
        self.crop, self.threshold = contract_crop(self.contract, self.path)
        side = list(inp.shape)[2:]
        if len(side) == 2 and all(isinstance(d, int) for d in side) and side != [self.crop.size] * 2:
            raise InputError(f"{self.path}: its graph takes {side[0]}x{side[1]} inputs, its contract says "
                             f"crop_size {self.crop.size}")
        c = self.contract
        self.in_chans = len(c.get("input_channels", RGB_CHANNELS))
        self.depth_source = str(c.get("depth_source", "none"))
        self.name = "onnxruntime"

    def __call__(self, x) -> dict[str, np.ndarray]:
        """(N, 4, S, S) float -> {"amodal", ["occluded"]}: (N, S, S) float32 probabilities."""
        x = x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
        res = self.session.run(self.outputs, {self.input_name: np.ascontiguousarray(x, dtype=self.input_dtype)})
        return {k: np.asarray(v, dtype=np.float32)[:, 0] for k, v in zip(self.outputs, res)}


def contract_crop(c: dict, path) -> tuple[CropSpec, float]:
    """The crop convention and mask threshold of an exported model's contract, checked.

    Raises:
        InputError: naming the model and the value outside its meaning.
    """
    def number(key, default=None):
        v = c.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{path}: its contract's {key} is {v!r:.40}, not a number")
        return v

    size, pad, enlarge, threshold = (number("crop_size"), number("crop_pad"), number("crop_enlarge"),
                                     number("threshold", 0.5))
    if not crop_size_ok(size):
        raise InputError(f"{path}: its contract's crop_size is {size}, not {CROP_SIZE_RULE}")
    if pad < 0 or enlarge < 0:
        raise InputError(f"{path}: its contract's crop_pad / crop_enlarge must be >= 0, got {pad} / {enlarge}")
    if not 0 < threshold < 1:
        raise InputError(f"{path}: its contract's threshold is {threshold}, not a probability in (0, 1)")
    return CropSpec(size, float(pad), float(enlarge)), float(threshold)


def is_onnx_file(path: str | Path) -> bool:
    """True for a ``.onnx`` name (checkpoints are ``.pt`` / ``.pth``)."""
    return Path(path).suffix.lower() == ".onnx"


class Predictor:
    """Batched amodal inference with the ViTA-Seg protocol (crop, predict, paste back, > 0.5).

    Args:
        model: a ``VitaSeg`` model (run eagerly with PyTorch) or a backend
            (``TorchBackend``, ``OrtBackend``, or any callable mapping an (N, 4, S, S) float32
            array to ``{"amodal": (N, S, S)[, "occluded": ...]}`` probabilities with a
            ``has_occluded_head`` attribute).
        crop: crop convention; its ``size`` is the network input side.
        device: where a ``VitaSeg`` model runs.
        batch_size: crops per forward pass.
        amp: for a ``VitaSeg`` model: ``"auto"`` (bf16 on CUDA), ``"bf16"`` or ``"off"``.
    """

    def __init__(self, model, crop: CropSpec, device: str | torch.device = "auto", batch_size: int = 16, amp: str = "auto",
                 depth_source: str | None = None):
        if isinstance(model, VitaSeg):
            model = TorchBackend(model, device, amp, channels_last=False)
        self.backend = model
        self.crop, self.batch_size = crop, max(1, int(batch_size))
        # Which depth an RGB-D model was trained on ("ideal" / "sensor"): what evaluate and
        # predict read from a record by default. "none" for an RGB model.
        self.depth_source = depth_source or getattr(model, "depth_source", None) or (
            "ideal" if self.takes_depth else "none")

    @property
    def takes_depth(self) -> bool:
        """True for an RGB-D model: ``predict`` then needs the image's depth."""
        return int(getattr(self.backend, "in_chans", len(RGB_CHANNELS))) > len(RGB_CHANNELS)

    @property
    def model(self) -> VitaSeg | None:
        """The PyTorch model of a torch backend (None for ONNX Runtime)."""
        return getattr(self.backend, "model", None)

    @classmethod
    def from_checkpoint(cls, path, device: str = "auto", batch_size: int = 16, amp: str = "auto",
                        crop: CropSpec | None = None, backend: str = "eager", compile_mode: str | None = None,
                        channels_last: bool | None = None) -> "Predictor":
        """A PyTorch predictor from a trainer checkpoint (``backend`` ``"eager"`` or ``"compile"``)."""
        if backend not in ("eager", "compile"):
            raise InputError(f"backend {backend!r} needs an exported model; a checkpoint runs 'eager' or 'compile'")
        model, info = load_trained_model(path)
        tb = TorchBackend(model, device, amp, compile=backend == "compile", compile_mode=compile_mode,
                          channels_last=channels_last)
        return cls(tb, crop or info["crop"], batch_size=batch_size, depth_source=info["depth"])

    @classmethod
    def from_onnx(cls, path, device: str = "auto", batch_size: int = 16, threads: int = 0,
                  providers: list | None = None) -> "Predictor":
        """An ONNX Runtime predictor from an exported model; the crop convention is the file's."""
        ob = OrtBackend(path, device, threads, providers=providers)
        return cls(ob, ob.crop, batch_size=batch_size)

    @classmethod
    def load(cls, path, device: str = "auto", batch_size: int = 16, backend: str = "auto", **kw) -> "Predictor":
        """``from_onnx`` for a ``.onnx`` file, else ``from_checkpoint`` (``backend`` ``auto``/``eager``: eager)."""
        if backend not in ("auto", *BACKENDS):
            raise InputError(f"unknown backend {backend!r}; choose one of auto, {', '.join(BACKENDS)}")
        if is_onnx_file(path):
            if backend not in ("auto", "onnxruntime"):
                raise InputError(f"{path} is an ONNX model; it runs with backend onnxruntime, not {backend}")
            return cls.from_onnx(path, device, batch_size, **kw)
        if backend == "onnxruntime":
            raise InputError(f"{path} is not an .onnx file; export it first (python -m train.export)")
        return cls.from_checkpoint(path, device, batch_size, backend="eager" if backend == "auto" else backend, **kw)

    @property
    def has_occluded_head(self) -> bool:
        return bool(self.backend.has_occluded_head)

    def forward_crops(self, inputs) -> dict[str, torch.Tensor]:
        """Probabilities for a stack of crops: (N, C, S, S) -> {"amodal", ["occluded"]}: (N, S, S) float (CPU)."""
        inputs = torch.as_tensor(inputs)
        n = len(inputs)
        pad = bool(getattr(self.backend, "compiled", False))
        out: dict[str, list] = {}
        for i in range(0, n, self.batch_size):
            x = inputs[i : i + self.batch_size]
            m = len(x)
            if pad and m < self.batch_size:  # one static shape for a compiled graph
                x = torch.cat([x, x.new_zeros((self.batch_size - m, *x.shape[1:]))])
            for k, v in self.backend(x).items():
                out.setdefault(k, []).append(torch.as_tensor(v)[:m])
        return {k: torch.cat(v) for k, v in out.items()}

    def crops(self, image: np.ndarray, visible_masks: np.ndarray, boxes=None,
              depth: np.ndarray | None = None) -> tuple[torch.Tensor, list]:
        """Network inputs (K, C, S, S) and clipped crop boxes for an image's instances (C = 6
        with the two channels of ``depth``, (H, W) metres, for an RGB-D model)."""
        h, w = image.shape[:2]
        s = self.crop.size
        crop_boxes, inputs = [], []
        for i, vis in enumerate(visible_masks):
            bbox = boxes[i] if boxes is not None else mask_bbox(vis)
            box = crop_box(bbox, self.crop, h, w)
            crop_boxes.append(box)
            vis_c = crop_resize(vis, box, s, True)
            d = normalise_depth(crop_depth(depth, box, s), vis_c) if depth is not None else None
            inputs.append(make_input(crop_resize(image, box, s, False), vis_c, d))
        return torch.stack(inputs), crop_boxes

    def predict(self, image: np.ndarray, visible_masks: np.ndarray, boxes=None, depth: np.ndarray | None = None) -> Prediction:
        """Predict amodal and occluded masks for every visible mask of one image.

        Args:
            image: (H, W, 3) uint8 RGB.
            visible_masks: (K, H, W) bool, one visible (modal) mask per instance, any K.
            boxes: optional K ``(x, y, w, h)`` boxes to crop on instead of the visible boxes.
            depth: (H, W) float depth in metres registered to the image, 0 = invalid; required
                by an RGB-D model (``takes_depth``), refused by an RGB one.

        Returns:
            ``Prediction`` at full image resolution.
        """
        image = np.asarray(image)
        visible_masks = np.asarray(visible_masks, dtype=bool)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
        h, w = image.shape[:2]
        if visible_masks.ndim != 3 or visible_masks.shape[1:] != (h, w):
            raise ValueError(f"visible_masks must be (K, {h}, {w}), got {visible_masks.shape}")
        if boxes is not None and len(boxes) != len(visible_masks):
            raise ValueError(f"got {len(boxes)} boxes for {len(visible_masks)} visible masks")
        if self.takes_depth and depth is None:
            raise ValueError("this model takes RGB-D input: pass depth, (H, W) metres with 0 = invalid")
        if depth is not None:
            if not self.takes_depth:
                raise ValueError("this model takes RGB only (trained with data.depth none): do not pass depth")
            depth = np.asarray(depth, np.float32)
            if depth.shape != (h, w) or not np.isfinite(depth).all() or (depth < 0).any():
                raise ValueError(f"depth must be ({h}, {w}) finite metres >= 0, got {depth.shape}")
        k = len(visible_masks)
        if k == 0:
            empty = np.zeros((0, h, w), bool)
            return Prediction(empty, empty.copy(), np.zeros(0, np.float32), [], self.has_occluded_head, empty.copy())
        inputs, crop_boxes = self.crops(image, visible_masks, boxes, depth)
        probs = self.forward_crops(inputs)
        amodal = np.zeros((k, h, w), bool)
        occluded = np.zeros((k, h, w), bool)
        scores = np.zeros(k, np.float32)
        for i, box in enumerate(crop_boxes):
            full = paste_back(probs["amodal"][i], box, h, w)
            amodal[i] = (full > 0.5).numpy()
            scores[i] = float(full[full > 0.5].mean()) if amodal[i].any() else 0.0
            if "occluded" in probs:
                occluded[i] = (paste_back(probs["occluded"][i], box, h, w) > 0.5).numpy()
            else:
                occluded[i] = amodal[i] & ~visible_masks[i]
        return Prediction(amodal, occluded, scores, crop_boxes, "occluded" in probs, visible_masks)
