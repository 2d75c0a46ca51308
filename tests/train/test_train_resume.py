"""Done-when 4: stop-and-resume gives exactly the weights of an uninterrupted run."""

import torch

from train import fit
from train.config import config_from_dict, dump_toml
from train.checkpoint import load_checkpoint


def config(tmp_path, root, out):
    return write_toml(tmp_path / f"{out}.toml", {
        "model": {"name": "vita_dual_micro", "drop_path": 0.1},
        "data": {"root": str(root), "crop_size": 32, "num_workers": 0},
        "augment": {"mask_morph": 0.5, "box_jitter": 0.1},
        "optim": {"lr": 1e-3, "batch_size": 4, "grad_accum": 2, "warmup_steps": 3, "schedule": "cosine"},
        "loss": {"kind": "bce_dice"},
        "train": {"out_dir": str(tmp_path / out), "max_steps": 9, "log_every": 1, "eval_every": -1, "ckpt_every": 4},
    })


def test_stop_and_resume_matches_uninterrupted_run(tiny_root, tmp_path):
    fit.main(["--config", config(tmp_path, tiny_root, "full")])
    cfg = config(tmp_path, tiny_root, "split")
    fit.main(["--config", cfg, "--stop-after", "3"])
    stopped = load_checkpoint(tmp_path / "split" / "last.pt")
    assert stopped["state"]["step"] == 3 and stopped["state"]["micro"] > 0  # stopped mid-epoch
    fit.main(["--config", cfg, "--stop-after", "2", "--resume", "auto"])  # stop again, across an epoch end
    fit.main(["--resume", str(tmp_path / "split" / "last.pt")])  # stored config, to the end

    full = load_checkpoint(tmp_path / "full" / "last.pt")
    resumed = load_checkpoint(tmp_path / "split" / "last.pt")
    assert full["state"] == resumed["state"] and full["state"]["step"] == 9
    assert full["state"]["epoch"] >= 1
    for key, value in full["model"].items():
        assert torch.equal(value, resumed["model"][key]), key
    for a, b in zip(full["optimizer"]["state"].values(), resumed["optimizer"]["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"])
    assert full["scheduler"]["last_epoch"] == resumed["scheduler"]["last_epoch"] == 9


def test_init_from_transfers_matching_weights(tiny_root, tmp_path):
    fit.main(["--config", config(tmp_path, tiny_root, "src"), "--set", "train.max_steps=1"])
    src = load_checkpoint(tmp_path / "src" / "last.pt")
    cfg = config(tmp_path, tiny_root, "dst")
    fit.main(["--config", cfg, "--init-from", str(tmp_path / "src" / "last.pt"),
              "--set", "model.name=vita_single_micro", "--set", "train.max_steps=1", "--set", "optim.lr=1e-12",
              "--set", "model.drop_path=0.0"])
    dst = load_checkpoint(tmp_path / "dst" / "last.pt")
    assert dst["config"]["model"]["init_from"].endswith("last.pt")
    w = "encoder.blocks.0.attn.qkv.weight"
    assert torch.allclose(src["model"][w], dst["model"][w], atol=1e-8)


def write_toml(path, sections: dict) -> str:
    """Write a config (validated first) as TOML; returns the path."""
    config_from_dict(sections, str(path))
    path.write_text(dump_toml(sections))
    return str(path)
