"""Shared fixtures for the trainer tests: a toy amodal set and a tiny training config."""

from __future__ import annotations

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

