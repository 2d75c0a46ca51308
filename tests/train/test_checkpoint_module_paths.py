"""A trainer checkpoint names no module of this project, so moving modules cannot strand one.

``torch.save`` pickles any object by its module path (``pipeline.core.config.SceneConfig``);
the trainer saves tensors and plain values only and reads with ``weights_only=True``, so no
path is stored and none needs mapping when modules move (issue 35's regrouping of
pipeline/core). These tests hold that: what the trainer's own save writes names no project
module, and a checkpoint that does name one (the pre-regrouping ``pipeline.core.config``) is
refused as unsafe, as it always was, rather than failing on the missing module.
"""

import pickletools
import sys
import types
import zipfile

import pytest
import torch

from train.checkpoint import TrainState, load_checkpoint, save_checkpoint
from train.errors import InputError

PROJECT = ("pipeline", "train", "blender_addon")


def pickled_globals(path) -> set[str]:
    """'module name' of every global the checkpoint's pickle refers to."""
    with zipfile.ZipFile(path) as zf:
        data = zf.read(next(n for n in zf.namelist() if n.endswith("/data.pkl")))
    names, strings = set(), []
    for op, arg, _ in pickletools.genops(data):
        if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE"):
            strings.append(arg)
        elif op.name == "GLOBAL":
            names.add(arg)
        elif op.name == "STACK_GLOBAL":
            names.add(f"{strings[-2]} {strings[-1]}")
    return names


def test_the_trainers_checkpoint_names_no_project_module(tmp_path):
    model = torch.nn.Linear(4, 2)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1.0)
    path = save_checkpoint(tmp_path / "last.pt", model, optimizer, scheduler, TrainState(step=3),
                           {"data": {"root": str(tmp_path)}, "model": {"name": "vita_single"}},
                           fingerprint={"dataset": {"files": 1}})
    names = pickled_globals(path)
    assert any(n.startswith("torch") for n in names)  # the reader sees the pickle's globals
    assert not [n for n in names if n.split(".")[0].split(" ")[0] in PROJECT], names
    assert load_checkpoint(path)["state"]["step"] == 3


def test_a_checkpoint_naming_a_pre_regrouping_module_is_refused_for_safety(tmp_path, monkeypatch):
    # A pickle as it would be written with the pre-regrouping module in place.
    old = types.ModuleType("pipeline.core.config")
    old.SceneConfig = type("SceneConfig", (), {"__module__": "pipeline.core.config"})
    monkeypatch.setitem(sys.modules, "pipeline.core.config", old)
    path = tmp_path / "old.pt"
    torch.save({"format_version": 1, "config": old.SceneConfig()}, path)
    monkeypatch.undo()
    assert "pipeline.core.config SceneConfig" in pickled_globals(path)
    with pytest.raises(InputError, match=r"refused for safety.*pipeline\.core\.config\.SceneConfig"):
        load_checkpoint(path)
