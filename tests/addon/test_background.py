"""The background-job machinery (blender_addon/background.py) with real child processes, under the bpy module."""

import os
import subprocess
import sys
import time

import pytest
from support import process_alive, until_stopped


def _job(addon, code: str):
    return addon.jobs.DatasetJob([sys.executable, "-c", code])


def _reaped(job) -> bool:
    """The process is gone from the process table: exited and waited for (a zombie stays listed)."""
    return not os.path.exists(f"/proc/{job.pid}")


def test_a_failing_finished_callback_is_one_line_and_frees_the_slot(addon, bpy_module, tmp_path):
    bg = addon.background
    tmp = tmp_path / "job-folder"
    tmp.mkdir()
    calls = []

    def finished(job):
        calls.append(job)
        raise FileNotFoundError(2, "No such file or directory", "preview.npz")

    run = bg.Run(bg.PREVIEW, _job(addon, "print('[0/2] Rendering the image'); print('[2/2] Done')"), str(tmp),
                 finished)
    bg.start(run)
    assert bg.running(bg.PREVIEW) is run.job and bpy_module.context.window_manager.amodal_preview.running
    status = bg.wait(run, 60)
    st = bpy_module.context.window_manager.amodal_preview
    assert status == st.status == "Render Preview failed: FileNotFoundError: [Errno 2] No such file or " \
                                  "directory: 'preview.npz'"
    assert st.failed and not st.running and "\n" not in st.status
    assert len(calls) == 1 and bg.running(bg.PREVIEW) is None
    assert not tmp.exists() and _reaped(run.job)
    # The slot is free: the next job runs and finishes normally.
    again = bg.Run(bg.PREVIEW, _job(addon, "print('[2/2] Done')"), None, lambda job: "shown")
    bg.start(again)
    assert bg.wait(again, 60) == "shown" and not st.failed


def test_a_child_that_raises_is_one_readable_line(addon, bpy_module):
    bg = addon.background
    run = bg.Run(bg.DATASET, _job(addon, "import sys\nprint('[0/2] x')\nraise ValueError('mesh folder is empty')"),
                 None)
    bg.start(run)
    status = bg.wait(run, 60)
    assert status == "Failed (exit 1): ValueError: mesh folder is empty"
    assert bpy_module.context.window_manager.amodal_job.failed and _reaped(run.job)


@pytest.mark.parametrize("how", ["unregister", "load a file"])
def test_running_jobs_are_stopped_and_reaped_when_the_addon_goes_or_a_file_loads(addon, bpy_module, tmp_path, how):
    bg = addon.background
    tmp = tmp_path / "job-folder"
    tmp.mkdir()
    stop = tmp_path / "stop"
    run = bg.Run(bg.DATASET, _job(addon, until_stopped(stop, "print('[0/3] x', flush=True)")), str(tmp))
    try:
        bg.start(run)
        assert run.job.running
        if how == "unregister":
            addon.unregister()
            addon.register()  # for the fixture, which unregisters again
        else:
            bpy_module.ops.wm.read_factory_settings(use_empty=True)
        assert _reaped(run.job) and not tmp.exists() and bg.running(bg.DATASET) is None
        assert run.job.state == "cancelled"
        assert not bpy_module.context.window_manager.amodal_job.running
    finally:
        stop.touch()  # ends the job where the stop under test failed


def test_quitting_with_a_job_running_stops_its_process(tmp_path):
    """Blender calls no unregister when it quits; the job's process must not outlive it."""
    script = tmp_path / "quit.py"
    stop = tmp_path / "stop"
    script.write_text(
        "import sys, bpy, blender_addon\n"
        "blender_addon.register()\n"
        "bg, jobs = blender_addon.background, blender_addon.jobs\n"
        f"job = jobs.DatasetJob([sys.executable, '-c', {until_stopped(stop)!r}])\n"
        "bg.start(bg.Run(bg.DATASET, job, None))\n"
        "print(job.pid, flush=True)\n")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        proc = subprocess.run([sys.executable, str(script)], cwd=root, capture_output=True, text=True, timeout=300,
                              env=dict(os.environ, PYTHONPATH=root))
        assert proc.returncode == 0, proc.stderr[-2000:]
        pid = int(proc.stdout.split()[-1])
        deadline = time.monotonic() + 30  # stopped at exit; then reaped by init (or a zombie where init does not)
        while process_alive(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not process_alive(pid), "the job's process outlived the Blender that started it"
    finally:
        stop.touch()
