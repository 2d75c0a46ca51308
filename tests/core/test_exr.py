"""The numpy EXR reader against files written by the OpenEXR library itself."""

import numpy as np
import pytest

from pipeline.core.sensors.exr import ExrError, read_exr

OpenEXR = pytest.importorskip("OpenEXR")


def channels(rng, h=37, w=29):
    return {"R": rng.random((h, w)).astype(np.float32), "Z": (rng.random((h, w)) * 9).astype(np.float16),
            "X": rng.integers(0, 40, (h, w)).astype(np.uint32)}


@pytest.mark.parametrize("compression", ["NO_COMPRESSION", "ZIPS_COMPRESSION", "ZIP_COMPRESSION"])
def test_single_and_multi_part_files_read_back_exactly(tmp_path, compression, monkeypatch):
    import pipeline.core.sensors.exr as exr

    fast = []
    real = exr._uncompressed_rows
    monkeypatch.setattr(exr, "_uncompressed_rows", lambda *a: fast.append(real(*a)) or fast[-1])
    rng = np.random.default_rng(3)
    a, b = channels(rng), channels(rng)
    header = {"compression": getattr(OpenEXR, compression), "type": OpenEXR.scanlineimage}
    single = tmp_path / "single.exr"
    with OpenEXR.File(header, {f"L.A.{k}": v for k, v in a.items()}) as f:
        f.write(str(single))
    got = read_exr(str(single))
    assert set(got) == {f"L.A.{k}" for k in a}
    for k, v in a.items():
        assert np.array_equal(got[f"L.A.{k}"], v.astype(np.float32) if v.dtype == np.float16 else v)

    multi = tmp_path / "multi.exr"
    parts = [OpenEXR.Part(dict(header, name="L.A"), {f"L.A.{k}": v for k, v in a.items()}),
             OpenEXR.Part(dict(header, name="L.B"), {f"L.B.{k}": v for k, v in b.items()})]
    with OpenEXR.File(parts) as f:
        f.write(str(multi))
    got = read_exr(str(multi))
    assert np.array_equal(got["L.B.R"], b["R"]) and np.array_equal(got["L.A.X"], a["X"])
    assert np.array_equal(got["L.B.Z"], b["Z"].astype(np.float32))
    # Uncompressed files (Blender's temporary pass files) are read in one piece, the others row by row.
    assert len(fast) == 3 and all((f is not None) == (compression == "NO_COMPRESSION") for f in fast)


def test_not_an_exr_is_a_clear_error(tmp_path):
    p = tmp_path / "x.exr"
    p.write_bytes(b"not an image")
    with pytest.raises(ExrError, match="not an OpenEXR file"):
        read_exr(str(p))
