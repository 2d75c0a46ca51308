"""Shared fixtures for the trainer tests: a toy amodal set and a tiny training config."""

from __future__ import annotations

import shutil

import pytest

from train.data.toy import export_toy_dataset


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: trains a model for a while; still runs in CI")


@pytest.fixture(scope="session")
def toy_root(tmp_path_factory):
    """A toy set in this project's export schema: 200 training and 40 validation images."""
    return export_toy_dataset(tmp_path_factory.mktemp("toy"), {"train": 200, "val": 40}, seed=7, size=128)


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory):
    """A very small toy set for quick resume / DDP runs (64 px images)."""
    return export_toy_dataset(tmp_path_factory.mktemp("tiny"), {"train": 12, "val": 4}, seed=3, size=64)



@pytest.fixture(scope="session")
def micro_checkpoint(tiny_root, tmp_path_factory):
    """A dual-head micro model after one step on ``tiny_root`` (32 px crops): for tests of the
    commands' plumbing, not of what the model learned."""
    from train import fit
    from train.config import config_from_dict, dump_toml

    out = tmp_path_factory.mktemp("micro")
    sections = {"model": {"name": "vita_dual_micro"}, "data": {"root": str(tiny_root), "crop_size": 32, "num_workers": 0},
                "optim": {"lr": 1e-3, "batch_size": 4, "warmup_steps": 1},
                "train": {"out_dir": str(out / "run"), "max_steps": 1, "eval_every": -1, "threads": 1}}
    config_from_dict(sections, "test")
    (out / "c.toml").write_text(dump_toml(sections))
    fit.main(["--config", str(out / "c.toml")])
    return out / "run" / "last.pt"


@pytest.fixture
def tiny_copy(tiny_root, tmp_path):
    """A private copy of ``tiny_root`` at ``tmp_path / "data"``, for a test that edits the set or
    writes next to it."""
    dst = tmp_path / "data"
    shutil.copytree(tiny_root, dst)
    return dst
