"""The one command runner: every ``main`` in ``pipeline/``, ``train/`` and ``blender_addon/``
ends through :func:`run`, so every command maps its outcome to the same exit codes.

==== ===================================================================================
code meaning
==== ===================================================================================
0    done
1    failed while working: a render, pip, a stage, a check that found violations, an
     ``OSError`` while working (disk full, a folder made read-only mid-run); one
     ``error:`` line says what (an unexpected exception also prints its traceback: a bug)
2    bad input: a preset, config, flag, file or folder the user named (:class:`BadInput`
     and its subclasses, ``ConfigError`` among them, and argparse's usage errors through
     :class:`ArgumentParser`); one ``error:`` line naming it, never a traceback
130  interrupted (Ctrl-C, or SIGTERM where a command turns it into ``KeyboardInterrupt``);
     one ``interrupted:`` line
==== ===================================================================================

The ``OSError`` policy, decided once: an output path the user named is checked before any
work (:func:`check_output_file`, :func:`check_output_folder`) and a path that cannot be
written there is bad input (2); an ``OSError`` that reaches the runner happened while
working and is a failure (1), said in one line naming the file. A file the user named that
does not exist is :class:`MissingInput` (2; it is also a ``FileNotFoundError``).

Standard library only: the bpy-free core, the trainer and the add-on's background jobs all
import it.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import traceback
from typing import Callable

__all__ = ["DONE", "FAILED", "BAD_INPUT", "INTERRUPTED", "EXIT_CODES", "BadInput", "MissingInput", "Failed",
           "ArgumentParser", "run", "command", "check_output_file", "check_output_folder"]

DONE, FAILED, BAD_INPUT, INTERRUPTED = 0, 1, 2, 130
EXIT_CODES = {DONE: "done", FAILED: "failed while working", BAD_INPUT: "bad input", INTERRUPTED: "interrupted"}


class BadInput(ValueError):
    """Bad input from the user: a file, folder, key or flag, which the message names (exit 2)."""


class MissingInput(BadInput, FileNotFoundError):
    """A file or folder the user named does not exist (exit 2); also a ``FileNotFoundError``."""


class Failed(RuntimeError):
    """A failure while working that the message says in full (exit 1, no traceback)."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are :class:`BadInput`: one ``error:`` line
    (naming the flag, and where the usage is) instead of argparse's usage block."""

    def error(self, message):
        raise BadInput(f"{message} (usage: {self.prog} --help)")


def _say(line: str) -> None:
    sys.stdout.flush()
    print(line, file=sys.stderr, flush=True)


def _os_error(exc: OSError) -> str:
    where = exc.filename if exc.filename is not None else ""
    why = exc.strerror or str(exc) or type(exc).__name__
    return f"{where}: {why}" if where else why


def run(main: Callable, argv: list[str] | None = None, *, what: str = "", interrupted: str = "") -> int:
    """Run ``main(argv)`` and return its exit code from the table above.

    Args:
        main: the command; it returns an exit code (an int), or anything else for 0, and
            raises to fail.
        argv: its arguments (None: the process's).
        what: names the work in a failure's line (``error: rendering failed: ...``).
        interrupted: what the ``interrupted:`` line adds (e.g. how to resume).
    """
    failed = f"{what} failed" if what else "failed"
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's --help (0); a command's own exit
        if exc.code is None or isinstance(exc.code, int):
            return exc.code or DONE
        _say(str(exc.code) if str(exc.code).startswith("error:") else f"error: {exc.code}")
        return FAILED
    except BadInput as exc:
        _say(f"error: {exc}")
        return BAD_INPUT
    except KeyboardInterrupt:
        _say(f"interrupted: {interrupted}" if interrupted else "interrupted")
        return INTERRUPTED
    except Failed as exc:
        _say(f"error: {exc}")
        return FAILED
    except subprocess.CalledProcessError as exc:
        cmd = shlex.join(map(str, exc.cmd)) if isinstance(exc.cmd, (list, tuple)) else str(exc.cmd)
        _say(f"error: {failed}: {cmd} exited with status {exc.returncode} (its output is above)")
        return FAILED
    except OSError as exc:
        _say(f"error: {failed}: {_os_error(exc)}")
        return FAILED
    except Exception as exc:  # a bug, not the user's input: its traceback, then the one line
        traceback.print_exc()
        _say(f"error: {failed}: {type(exc).__name__}: {exc}")
        return FAILED
    return code if isinstance(code, int) and not isinstance(code, bool) else DONE



def command(main: Callable, *, what: str = "", interrupted: str = "") -> Callable[..., int]:
    """``main`` as a command: a function of ``argv`` (None: the process's) that returns its exit
    code through :func:`run`; what a module's ``__main__`` block and its entry point call."""
    def entry(argv: list[str] | None = None) -> int:
        return run(main, argv, what=what, interrupted=interrupted)
    return entry

def _first_existing(path: str) -> str:
    """The nearest ancestor of ``path`` (itself included) that exists."""
    probe = os.path.abspath(path)
    while not os.path.lexists(probe):
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    return probe


def _check_ancestors(path: str, flag: str) -> None:
    parent = _first_existing(os.path.dirname(os.path.abspath(path)))
    if not os.path.isdir(parent):
        raise BadInput(f"{flag} {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BadInput(f"{flag} {path}: cannot write in {parent} (permission denied)")


def _given(path, flag: str, what: str) -> str:
    """``path`` as a string; an empty one is bad input naming ``flag``."""
    path = os.fspath(path)
    if not path:
        raise BadInput(f"{flag}: empty path; give {what}")
    return path


def check_output_file(path, flag: str) -> str:
    """Check, before any work and writing nothing, that ``path`` can become a file.

    It may exist as a file (it is replaced); it must not be a folder; its nearest existing
    ancestor must be a writable folder (missing folders are created when it is written).

    Raises:
        BadInput: naming ``flag`` and the path.
    """
    path = _given(path, flag, "a file name")
    if os.path.isdir(path):
        raise BadInput(f"{flag} {path}: is a folder; give a file name such as {os.path.join(path, 'out')}")
    if os.path.lexists(path) and not os.path.isfile(path):
        raise BadInput(f"{flag} {path}: exists and is not a regular file")
    _check_ancestors(path, flag)  # a file is replaced by a rename: its folder must be writable
    return path


def check_output_folder(path, flag: str) -> str:
    """Check, before any work and writing nothing, that ``path`` is or can become a folder.

    Raises:
        BadInput: naming ``flag`` and the path.
    """
    path = _given(path, flag, "a folder")
    if os.path.lexists(path):
        if not os.path.isdir(path):
            raise BadInput(f"{flag} {path}: is a file, not a folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise BadInput(f"{flag} {path}: cannot write in it (permission denied)")
        return path
    _check_ancestors(path, flag)
    return path
