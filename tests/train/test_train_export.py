"""ONNX export (train.export), the predictor's backends, and the docs' ONNX example."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.core.base.runner import run as run_command
from support import image_instances
from train import fit
from train.config import dump_toml
from train.data import load_annotations, read_rgb, resolve_split
from train.data.crop import CropSpec
from train.export import ProbabilityHead, read_contract
from train.export import main as export_main
from train.predictor import OrtBackend, Predictor, load_trained_model

ort = pytest.importorskip("onnxruntime")
REPO = Path(__file__).resolve().parents[2]


def run(*args, timeout=900):
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def train_tiny(root, out, name):
    cfg = out / f"{name}.toml"
    cfg.write_text(dump_toml({
        "model": {"name": name},
        "data": {"root": str(root), "crop_size": 32, "num_workers": 0},
        "optim": {"lr": 1e-3, "batch_size": 4, "warmup_steps": 1},
        "train": {"out_dir": str(out / name), "max_steps": 2, "eval_every": -1},
    }))
    fit.main(["--config", str(cfg)])
    ckpt = out / name / "last.pt"
    centre_heads(ckpt)
    return ckpt


def centre_heads(ckpt):
    """Shift the output biases of a 2-step model so its probabilities straddle 0.5 on real
    crops: the masks are then neither empty nor full, and paste-back / threshold differences
    between backends would show."""
    payload = torch.load(ckpt, weights_only=True)
    model, _ = load_trained_model(ckpt)
    x = crops_of(Path(payload["config"]["data"]["root"]), 32, "val")
    with torch.no_grad():
        logits = model(x)
    sd = payload["model"]
    for name, key in (("amodal", "decoder.amodal_head.1.bias"), ("occluded", "decoder.occluded_head.bias")):
        if name in logits:
            sd[key] = sd[key] - logits[name].median()
    torch.save(payload, ckpt)


@pytest.fixture(scope="module")
def exported(tiny_root, tmp_path_factory):
    """{head: (checkpoint, exported .onnx)} for a dual- and a single-head micro model."""
    out = tmp_path_factory.mktemp("export")
    models = {}
    for head in ("dual", "single"):
        ckpt = train_tiny(tiny_root, out, f"vita_{head}_micro")
        onnx_path = out / f"{head}.onnx"
        if head == "dual":  # the command line, as a user runs it
            proc = run("-m", "train.export", "--checkpoint", str(ckpt), "--out", str(onnx_path),
                       "--int8", str(out / "dual.int8.onnx"))
            assert proc.returncode == 0, proc.stderr
            assert "verified: max |p_onnxruntime - p_torch|" in proc.stderr and "Traceback" not in proc.stderr
        else:  # in this process (one interpreter start less)
            export_main(["--checkpoint", str(ckpt), "--out", str(onnx_path)])
        assert sorted(p.name for p in out.glob("*.onnx*")) == (["dual.int8.onnx", "dual.onnx"] if head == "dual" else
                                                               ["dual.int8.onnx", "dual.onnx", "single.onnx"])
        models[head] = (ckpt, onnx_path)
    return models


def crops_of(root, size, split=None, limit=12):
    """Network inputs cut from a dataset export with the predictor's crop code."""
    ann, images = resolve_split(root, split) if split else (root, root.parent.parent)
    data = load_annotations(ann, images)
    pred = Predictor(lambda x: None, CropSpec(size))
    out, by_image = [], {}
    for i, inst in enumerate(data.instances):
        by_image.setdefault(inst.image_id, []).append(i)
    for image_id, idx in sorted(by_image.items()):
        x, _ = pred.crops(read_rgb(data.images[image_id].path), np.stack([data.masks(i)[1] for i in idx]))
        out.append(x)
    return torch.cat(out)[:limit]


def max_prob_diff(ckpt, onnx_path, x):
    model, _ = load_trained_model(ckpt)
    with torch.no_grad():
        ref = [r[:, 0].numpy() for r in ProbabilityHead(model)(x)]
    got = OrtBackend(onnx_path, "cpu")(x.numpy())
    assert list(got) == (["amodal", "occluded"] if model.has_occluded_head else ["amodal"])
    return max(float(np.abs(got[k] - r).max()) for k, r in zip(got, ref))


@pytest.mark.parametrize("head", ["dual", "single"])
def test_onnx_probabilities_match_pytorch_on_toy_export_crops(exported, tiny_root, head):
    ckpt, onnx_path = exported[head]
    x = crops_of(tiny_root, 32, "val")
    assert len(x) >= 4 and set(np.unique(x[:, 3].numpy())) <= {0.0, 1.0}
    assert max_prob_diff(ckpt, onnx_path, x) < 1e-4  # fp32, several batch sizes below
    assert max_prob_diff(ckpt, onnx_path, x[:1]) < 1e-4


def test_onnx_probabilities_match_pytorch_on_rendered_export_crops(exported, tiny_dataset):
    """Crops of a real Blender render (the session's tiny 64x48 dataset)."""
    ann = sorted((tiny_dataset / "annotations").glob("*.json"))
    x = torch.cat([crops_of(a, 32) for a in ann if json.loads(a.read_text())["annotations"]])
    assert len(x) >= 4
    for head in ("dual", "single"):
        assert max_prob_diff(*exported[head], x) < 1e-4


def test_contract_in_metadata_and_dynamic_batch(exported):
    import onnx

    ckpt, onnx_path = exported["dual"]
    c = read_contract(onnx_path)
    assert c["head"] == "dual" and c["model"] == "vita_dual_micro" and c["outputs"] == ["amodal", "occluded"]
    assert c["input_layout"] == "NCHW" and c["input_channels"] == ["R", "G", "B", "visible"]
    assert c["crop_size"] == 32 and c["crop_pad"] == 0.2 and c["crop_enlarge"] == 0.0 and c["threshold"] == 0.5
    assert np.allclose(c["mean"], [0.485, 0.456, 0.406]) and np.allclose(c["std"], [0.229, 0.224, 0.225])
    assert c["source"]["step"] == 2 and len(c["source"]["sha256"]) == 64
    proto = onnx.load(str(onnx_path), load_external_data=False)
    props = {p.key: p.value for p in proto.metadata_props}
    assert props["amodal_studio.input_layout"] == "NCHW" and json.loads(props["amodal_studio.crop_size"]) == 32
    dims = proto.graph.input[0].type.tensor_type.shape.dim
    assert dims[0].dim_param and [d.dim_value for d in dims[1:]] == [4, 32, 32]
    session = OrtBackend(onnx_path, "cpu")
    for n in (1, 3, 9):
        out = session(np.zeros((n, 4, 32, 32), np.float32))
        assert out["amodal"].shape == out["occluded"].shape == (n, 32, 32)
        assert 0 <= out["amodal"].min() and out["amodal"].max() <= 1
    assert read_contract(exported["single"][1])["outputs"] == ["amodal"]
    assert "int8" in read_contract(onnx_path.with_name("dual.int8.onnx"))["precision"]


def test_predictor_backends_share_one_api(exported, tiny_root):
    ckpt, onnx_path = exported["dual"]
    image_id, image, visible = image_instances(tiny_root)
    eager = Predictor.load(ckpt, "cpu", batch_size=2).predict(image, visible)
    onnx_pred = Predictor.load(onnx_path, "cpu", batch_size=2)
    assert onnx_pred.crop.size == 32 and onnx_pred.has_occluded_head
    got = onnx_pred.predict(image, visible)
    assert len(visible) > 2  # more instances than one batch
    assert 0 < got.amodal.sum() < got.amodal.size and 0 < got.occluded.sum()
    for a, b in ((eager.amodal, got.amodal), (eager.occluded, got.occluded)):
        assert a.shape == b.shape == visible.shape and a.dtype == bool
        assert (a == b).mean() > 0.999
    assert got.boxes == eager.boxes and got.occluded_from_head
    assert onnx_pred.predict(image, visible[:0]).amodal.shape == (0, *visible.shape[1:])
    records = got.annotations(image_id=image_id)
    assert [r["area"] for r in records] == [int(m.sum()) for m in got.amodal]
    assert all(r["visible_area"] == int(v.sum()) for r, v in zip(records, visible))
    assert {"segmentation", "visible_mask", "occluded_mask", "inmodal_seg", "occlude_rate"} <= set(records[0])
    from pipeline.core.annotation.rle import decode_rle

    assert np.array_equal(decode_rle(records[0]["occluded_mask"]), got.occluded[0])
    with pytest.raises(ValueError, match="ONNX model; it runs with backend onnxruntime"):
        Predictor.load(onnx_path, backend="eager")
    single_ckpt, single_onnx = exported["single"]
    single = Predictor.from_onnx(single_onnx).predict(image, visible)
    assert not single.occluded_from_head and np.array_equal(single.occluded, single.amodal & ~visible)


@pytest.mark.slow
def test_compiled_backend_matches_eager(exported, tiny_root):
    ckpt, _ = exported["dual"]
    x = crops_of(tiny_root, 32, "val", limit=5)
    eager = Predictor.from_checkpoint(ckpt, "cpu", batch_size=4, channels_last=False).forward_crops(x)
    compiled = Predictor.from_checkpoint(ckpt, "cpu", batch_size=4, backend="compile").forward_crops(x)  # 4 + 1 padded
    for k in eager:
        assert compiled[k].shape == eager[k].shape == (5, 32, 32)
        assert float((compiled[k] - eager[k]).abs().max()) < 1e-4


def test_export_refuses_bad_checkpoints_with_exit_2(tmp_path, capsys):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    out = tmp_path / "out" / "model.onnx"
    proc = run("-m", "train.export", "--checkpoint", str(garbage), "--out", str(out))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"error: {garbage}: not a readable trainer checkpoint" in proc.stderr
    wrong = tmp_path / "wrong.pt"
    torch.save({"model": {"w": torch.zeros(1)}, "config": {"model": {"name": "vita_dual_micro"}}}, wrong)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    cases = [(tmp_path / "missing.pt", "checkpoint not found"), (wrong, "its weights are not this model's"),
             (foreign, "not a ViTA-Seg trainer checkpoint")]
    for ckpt, message in cases:  # the same command runner, in this process
        code = run_command(export_main, ["--checkpoint", str(ckpt), "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and str(ckpt) in err and message in err, err
    assert not (tmp_path / "out").exists()  # nothing written, not even the folder
    not_onnx = tmp_path / "x.onnx"
    not_onnx.write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="not a readable ONNX model"):
        Predictor.from_onnx(not_onnx)


def docs_example() -> str:
    """The ONNX example in docs/train.md (the python block under "Run an exported model")."""
    text = (REPO / "docs" / "train.md").read_text()
    section = text.split("### Run an exported model", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_docs_onnx_example_runs_and_matches_the_predictor(exported, tiny_root, tmp_path):
    from PIL import Image

    _, onnx_path = exported["dual"]
    script = tmp_path / "amodal_onnx.py"
    script.write_text(docs_example())
    _, image, visible = image_instances(tiny_root, instance=-1)
    Image.fromarray(image).save(tmp_path / "image.png")
    np.save(tmp_path / "visible.npy", visible)
    proc = subprocess.run([sys.executable, str(script), str(onnx_path), str(tmp_path / "image.png"),
                           str(tmp_path / "visible.npy"), str(tmp_path / "out.png")],
                          capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    drawn = np.asarray(Image.open(tmp_path / "out.png"))
    assert drawn.shape == image.shape and not np.array_equal(drawn, image)
    sys.path.insert(0, str(tmp_path))
    try:
        example = __import__("amodal_onnx")
    finally:
        sys.path.remove(str(tmp_path))
    session, contract = example.load(str(onnx_path))
    amodal, occluded = example.predict_amodal(session, contract, image, visible)
    ref = Predictor.from_onnx(onnx_path).predict(image, visible)
    assert amodal.any() and occluded.any()
    assert (amodal == ref.amodal).mean() > 0.999 and (occluded == ref.occluded).mean() > 0.999
