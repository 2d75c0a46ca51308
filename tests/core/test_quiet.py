"""pipeline.core.run.quiet: Blender's C-level noise is dropped around a call, everything else kept."""

import subprocess
import sys
import textwrap

from support import ROOT
from pipeline.core.run.quiet import is_noise

# A child that prints through the C library (as Blender's C code does), through os.write and
# through Python, inside blender_quiet, on both descriptors.
CHILD = textwrap.dedent("""
    import ctypes, os, sys
    sys.path.insert(0, {root!r})
    from pipeline.core.run.quiet import blender_quiet, set_verbose
    set_verbose({verbose})
    libc = ctypes.CDLL(None)
    print("before", flush=True)
    with blender_quiet():
        libc.printf(b"Fra:1 Mem:14.01M (Peak 14.01M) | Time:00:00.02 | Synchronizing object | Bin\\n")
        libc.printf(b"a C line that is not noise\\n")
        os.write(2, b"00:04.365  cycles           | WARNING CUEW initialization failed: Error opening the library\\n")
        os.write(2, b"Error: out of memory\\n")
        print("note: from Python inside")
        with blender_quiet():
            libc.printf(b"Fra:2 nested\\n")
    print("after", flush=True)
""")


def run_child(verbose: bool) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", CHILD.format(root=ROOT, verbose=verbose)],
                          capture_output=True, text=True, timeout=60)


def test_noise_is_dropped_and_every_other_line_kept_on_its_own_descriptor():
    proc = run_child(verbose=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == ["before", "a C line that is not noise", "note: from Python inside", "after"]
    assert proc.stderr.splitlines() == ["Error: out of memory"]


def test_verbose_keeps_blender_output_as_it_comes():
    proc = run_child(verbose=True)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout.splitlines()
    assert out[0] == "before" and out[-1] == "after"
    assert sum(line.startswith("Fra:") for line in out) == 2
    assert "CUEW initialization failed" in proc.stderr and "Error: out of memory" in proc.stderr


def test_the_noise_patterns():
    assert is_noise("Fra:12 Mem:15.34M (Peak 16.55M) | Time:00:00.06 | Scene, ViewLayer | Updating Camera")
    assert is_noise("00:01.685  cycles           | WARNING HIPEW initialization failed: Error opening HIP dynamic library")
    assert not is_noise("Frame 12 rendered")
    assert not is_noise("[1/3] train image 000001: 7 objects; 6.9 s/image (physics 1.6, render 4.7, masks 0.3)")
    assert not is_noise("cycles | ERROR CUDA device: out of memory")
