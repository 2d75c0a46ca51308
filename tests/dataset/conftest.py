"""Run the dataset checks as a pytest suite over any exported dataset.

    pytest tests/dataset --dataset DIR

Without ``--dataset`` the suite checks the session's ``quick_dataset`` render, so it also
runs as part of ``pytest tests``.
"""

import os

import pytest


def pytest_addoption(parser):
    # pytest calls this only for initial conftests (those on the command-line path); guard
    # against a second registration when the file is also reached another way.
    try:
        parser.addoption("--dataset", action="store", default=None, metavar="DIR",
                         help="dataset folder for tests/dataset (default: render presets/quick.toml)")
    except ValueError:
        pass


@pytest.fixture(scope="session")
def dataset_root(request):
    """The folder under test: ``--dataset DIR`` or the quick preset's render."""
    root = request.config.getoption("--dataset", default=None)
    if root is None:
        return str(request.getfixturevalue("quick_dataset"))
    if not os.path.isdir(root):
        pytest.exit(f"--dataset {root}: dataset folder not found", returncode=2)
    return root


@pytest.fixture(scope="session")
def dataset_view(dataset_root):
    """The dataset loaded once for every check."""
    from pipeline.core.checks.checks import load_dataset

    return load_dataset(dataset_root)
