"""Background jobs in the UI: an operator starts one, a timer follows it, the panel and status bar show it.

Render Preview and Generate Dataset run a second Blender (``jobs.py``) and return at once.
One ``bpy.app.timers`` function polls every running job, copies its progress into the
WindowManager property group the panel draws (``amodal_job``, ``amodal_preview``) and, when
the job has ended, runs its ``finished`` callback once, reaps the process and removes its
temporary folder, whatever ``finished`` does.

Why a timer and not a modal operator (which this was): a modal operator's handler belongs
to the window it started in, and when the operator changes the context window before it
returns FINISHED (Render Preview opened Blender's render window from ``modal()``), Blender
4.3 skips removing the handler (``wm_handler_operator_call`` cleans up only while
``CTX_wm_window`` is unchanged). The finished operator stayed live: the next timer event of
the window, the one of a Generate Dataset started later, ran its finished() a second time
on a deleted folder (the ``FileNotFoundError ... preview.npz`` traceback) and removed "its"
timer by a stale pointer that now pointed at Generate's timer, so Generate never polled
again: no progress, no "Done", an unreaped child. An application timer belongs to no window
and is called by Blender only while registered; :func:`_end` runs once per job because it
first takes the job out of ``_RUNNING``.

Without a UI (``blender -b``, the ``bpy`` module) no timer runs, so :func:`wait` follows
the job to its end in the caller: scripts and tests run the same code.
"""

from __future__ import annotations

import atexit
import os
import shlex
import shutil
import traceback
from dataclasses import dataclass, field
from typing import Callable

import bpy

__all__ = ["Kind", "DATASET", "PREVIEW", "Run", "start", "wait", "running", "cancel", "stop_all", "state",
           "draw_statusbar", "reset_states", "POLL_S"]

POLL_S = 0.25  # seconds between two polls of the running jobs


@dataclass(frozen=True)
class Kind:
    """One job slot: at most one job of each kind runs at a time."""

    key: str
    state_prop: str  # the WindowManager property group (props.AMODAL_PG_job) the panel draws
    title: str


DATASET = Kind("dataset", "amodal_job", "Generate Dataset")
PREVIEW = Kind("preview", "amodal_preview", "Render Preview")
KINDS = (DATASET, PREVIEW)


@dataclass
class Run:
    """A started job and what to do when it ends.

    Attributes:
        job: a jobs.DatasetJob (or PreviewJob).
        tmp: temporary folder removed when the job ends, or None.
        finished: called once with the job when it ended with exit code 0; returns the panel's
            status line. It must not hold the operator that started the job (freed by then).
    """

    kind: Kind
    job: object
    tmp: str | None
    finished: Callable = field(default=lambda job: job.status_line())


_RUNNING: dict = {}  # Kind.key -> Run


@atexit.register
def _stop_processes() -> None:
    """Blender quits with jobs running (it unregisters no add-on then): stop their processes too."""
    for run in list(_RUNNING.values()):
        run.job.cancel(grace_s=2.0)


def state(kind: Kind):
    """The WindowManager property group of ``kind`` (running, progress, status, ...)."""
    return getattr(bpy.context.window_manager, kind.state_prop)


def running(kind: Kind):
    """The running job of ``kind``, or None."""
    run = _RUNNING.get(kind.key)
    return run.job if run is not None else None


def start(run: Run) -> None:
    """Follow ``run``: the panel shows its progress from now on (another job of its kind must not run)."""
    if run.kind.key in _RUNNING:
        raise RuntimeError(f"{run.kind.title} is already running")
    _RUNNING[run.kind.key] = run
    st = state(run.kind)
    st.running, st.failed, st.done, st.total, st.progress = True, False, 0, 0, 0.0
    st.status, st.command = run.job.status_line(), shlex.join(run.job.argv)
    print(f"Amodal Studio: {st.command}", flush=True)
    if bpy.app.background:
        return
    if draw_statusbar not in getattr(bpy.types.STATUSBAR_HT_header.draw, "_draw_funcs", []):
        bpy.types.STATUSBAR_HT_header.append(draw_statusbar)
    if not bpy.app.timers.is_registered(_tick):
        bpy.app.timers.register(_tick, first_interval=POLL_S, persistent=True)
    _redraw()


def wait(run: Run, timeout_s: float) -> str:
    """Without a UI: poll ``run`` until it ends (cancelled after ``timeout_s``); returns the status line."""
    run.job.wait(timeout_s)
    if run.job.running:
        run.job.cancel()
    run.job.wait(60.0)
    _poll(run)
    if _RUNNING.get(run.kind.key) is run:  # the process did not even end after being stopped
        _end(run)
    return state(run.kind).status


def cancel(kind: Kind) -> None:
    """Stop the job of ``kind`` (the process is stopped and reaped now; the timer ends it)."""
    run = _RUNNING.get(kind.key)
    if run is not None:
        run.job.cancel()


def stop_all() -> None:
    """Cancel and end every job now (the add-on is unregistered or another file is loaded)."""
    for run in list(_RUNNING.values()):
        run.job.cancel()
        run.job.wait(10.0)
        _end(run)
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)


def reset_states() -> None:
    """Forget job states a loaded .blend file carries (saved while a job ran, say): no job runs then."""
    for kind in KINDS:
        if kind.key not in _RUNNING:
            st = state(kind)
            st.running, st.failed, st.done, st.total, st.progress, st.status = False, False, 0, 0, 0.0, ""


def _tick():
    for run in list(_RUNNING.values()):
        _poll(run)
    return POLL_S if _RUNNING else None


def _poll(run: Run) -> None:
    """Take the job's new output, show its progress; end it once its process has exited."""
    job, st = run.job, state(run.kind)
    try:
        for line in job.poll():
            if not line.startswith("Fra:"):
                print(f"[amodal] {line}", flush=True)
        st.done, st.total, st.progress, st.status = job.done, job.total, job.fraction, job.status_line()
    except Exception as exc:  # a bug here must not leave the slot taken: stop the job, say why
        traceback.print_exc()
        job.cancel()
        _end(run, error=f"{run.kind.title} failed: {type(exc).__name__}: {exc}")
        return
    if not job.running:
        _end(run)
    _redraw()


def _end(run: Run, error: str | None = None) -> None:
    """The job has ended: run ``finished`` once, then always free the slot, reap the process, clean up."""
    if _RUNNING.get(run.kind.key) is not run:
        return
    del _RUNNING[run.kind.key]
    job, st = run.job, state(run.kind)
    try:
        if error is not None:
            st.failed, st.status = True, error
        elif job.state == "done":
            st.status = run.finished(job)
        else:
            st.failed, st.status = job.state == "failed", job.status_line()
    except Exception as exc:  # one line in the panel, the traceback in the console
        traceback.print_exc()
        st.failed, st.status = True, f"{run.kind.title} failed: {type(exc).__name__}: {exc}"
    finally:
        st.running = False
        job.cancel()  # reaps the process if it has not been yet
        if run.tmp and os.path.isdir(run.tmp):
            shutil.rmtree(run.tmp, ignore_errors=True)
        if not _RUNNING and not bpy.app.background:
            try:
                bpy.types.STATUSBAR_HT_header.remove(draw_statusbar)
            except ValueError:
                pass
        print(f"Amodal Studio: {run.kind.title}: {st.status}", flush=True)
        _redraw()


def draw_statusbar(self, context):
    """Progress in Blender's status bar, visible from every workspace while a job runs."""
    for kind in KINDS:
        st = getattr(context.window_manager, kind.state_prop)
        if kind.key in _RUNNING:
            self.layout.progress(factor=st.progress, type="BAR", text=f"Amodal Studio {kind.title}: {st.status}")


def _redraw() -> None:
    wm = bpy.context.window_manager
    if wm is None:
        return
    for win in wm.windows:
        for area in win.screen.areas:
            if area.type in ("VIEW_3D", "STATUSBAR", "IMAGE_EDITOR"):
                area.tag_redraw()
