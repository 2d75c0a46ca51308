"""Crash-safe writes: whole files or none, with ordinary permissions."""

import os
import stat

from pipeline.core.base.fileio import TMP_PREFIX, atomic_write
from pipeline.core.folder.writer import remove_stray_temporaries


def test_atomic_write_replaces_whole_files_with_the_umask_permissions(tmp_path):
    path = tmp_path / "a" / "b.json"
    atomic_write(str(path), b"one")
    atomic_write(str(path), b"two")
    assert path.read_bytes() == b"two"
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert os.listdir(path.parent) == ["b.json"]


def test_stray_temporaries_are_removed(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / f"{TMP_PREFIX}abc").write_bytes(b"half")
    (tmp_path / "x" / "keep.png").write_bytes(b"whole")
    assert remove_stray_temporaries(str(tmp_path)) == 1
    assert os.listdir(tmp_path / "x") == ["keep.png"]


def test_a_folder_where_the_file_goes_is_named_not_the_temporary(tmp_path):
    """A folder in place of a dataset's occlusion.json: the error said '.tmp-...-occlusion.json: Is a directory'."""
    import pytest

    (tmp_path / "occlusion.json").mkdir()
    with pytest.raises(IsADirectoryError) as err:
        atomic_write(str(tmp_path / "occlusion.json"), b"{}")
    assert str(tmp_path / "occlusion.json") in str(err.value) and TMP_PREFIX not in str(err.value), str(err.value)
    assert os.listdir(tmp_path) == ["occlusion.json"]
