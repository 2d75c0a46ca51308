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

The same two checks keep a command from destroying data (bad input, 2, unless the command's
``--force``): an output may not be one of the command's own inputs (compared as files, so a
symlink or a hard link to an input is that input), nor replace what the command did not make,
recognised by content: a PyTorch checkpoint, a COCO annotation file, or a dataset folder and
what it holds (:func:`dataset_part`).

Standard library only: the bpy-free core, the trainer and the add-on's background jobs all
import it.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
import traceback
import zipfile
from typing import Callable, Iterable

__all__ = ["DONE", "FAILED", "BAD_INPUT", "INTERRUPTED", "EXIT_CODES", "BadInput", "MissingInput", "Failed",
           "ArgumentParser", "run", "command", "check_output_file", "check_output_folder", "is_torch_checkpoint",
           "is_coco_file", "is_dataset_folder", "dataset_part"]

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


# A dataset folder (``pipeline/core/folder/layout.py``, or a COCO-style download such as COCOA's) is
# recognised by ``is_dataset_folder``. Its files are everything in its subfolders and these two at
# its top; another file at the top (an evaluation report kept beside the data) is not one of them.
DATASET_TOP_FILES = ("config.toml", "fingerprint.json")
# torch.save's legacy (non-zip) format begins with its pickled magic number.
_TORCH_LEGACY_MAGIC = b"\x80\x02\x8a\x0al\xfc\x9cF\xf9 j\xa8P\x19"
_COCO_KEY = re.compile(rb'"(images|annotations)"\s*:\s*\[')
FORCE_HINT = "give another path, or --force to replace it anyway"


def is_torch_checkpoint(path: str) -> bool:
    """Whether ``path`` is a file ``torch.save`` wrote (a zip holding ``data.pkl``, or the legacy format)."""
    try:
        with open(path, "rb") as fh:
            if fh.read(len(_TORCH_LEGACY_MAGIC)) == _TORCH_LEGACY_MAGIC:
                return True
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as z:
                return any(n == "data.pkl" or n.endswith("/data.pkl") for n in z.namelist())
    except (OSError, zipfile.BadZipFile):
        return False
    return False


def is_coco_file(path: str, head: int = 1 << 20) -> bool:
    """Whether ``path`` is a COCO-style annotation file: a JSON object with an ``images`` or
    ``annotations`` list (read from its first MiB, so a large split file costs no parse)."""
    try:
        with open(path, "rb") as fh:
            text = fh.read(head)
    except OSError:
        return False
    return text.lstrip().startswith(b"{") and _COCO_KEY.search(text) is not None


def is_dataset_folder(path: str) -> bool:
    """Whether folder ``path`` is a dataset folder: it holds ``annotations/`` (with a JSON file),
    ``records/`` or ``fingerprint.json``."""
    ann = os.path.join(path, "annotations")
    if os.path.isdir(ann):
        try:
            if any(n.endswith(".json") for n in os.listdir(ann)):
                return True
        except OSError:
            pass
    return os.path.isdir(os.path.join(path, "records")) or os.path.isfile(os.path.join(path, "fingerprint.json"))


def dataset_part(path: str) -> str | None:
    """The dataset folder that ``path`` is, or is a file or folder of (``DATA``, ``DATA/images/train/1.png``,
    ``DATA/config.toml``; not ``DATA/eval.json``), or None."""
    real = os.path.realpath(path)
    probe = real
    while True:
        if os.path.isdir(probe) and is_dataset_folder(probe):
            rel = os.path.relpath(real, probe)
            top_file = os.sep not in rel and rel != "." and not os.path.isdir(real)
            if not top_file or rel in DATASET_TOP_FILES:
                return probe
        parent = os.path.dirname(probe)
        if parent == probe:
            return None
        probe = parent


def _same(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _inside(path: str, folder: str) -> bool:
    real, top = os.path.realpath(path), os.path.realpath(folder)
    return real == top or real.startswith(top.rstrip(os.sep) + os.sep)


def _check_inputs(path: str, flag: str, inputs: Iterable, writes: tuple = ()) -> None:
    """``path`` (or, for a folder, what the command writes in it) is none of ``inputs``."""
    targets = [path] + [os.path.join(path, w) for w in writes]
    for in_flag, given in inputs:
        if given is None or not os.fspath(given) or not os.path.lexists(given):
            continue
        given = os.fspath(given)
        for target in targets:
            if not os.path.lexists(target):
                continue
            if _same(target, given):
                where = "is" if target == path else f"would replace {target}, which is"
            elif target != path and os.path.isdir(target) and _inside(given, target):
                where = f"would write in {target}, which holds"
            else:
                continue
            raise BadInput(f"{flag} {path}: {where} the {in_flag} input ({given}); writing it would destroy "
                           f"this command's input; {FORCE_HINT}")


def _check_foreign(path: str, flag: str, own: Callable[[str], bool] | None) -> None:
    """An existing ``path`` is not a checkpoint, COCO file or dataset part the command did not make."""
    if not os.path.lexists(path):
        return
    if os.path.isfile(path) and is_torch_checkpoint(path):
        what = "holds a PyTorch checkpoint"
    elif os.path.isfile(path) and is_coco_file(path):
        what = "holds a COCO annotation file"
    else:
        root = dataset_part(path)
        if root is None:
            return
        what = f"is the dataset folder {root}" if _same(root, path) else f"is part of the dataset folder {root}"
    if own is not None and own(path):
        return
    raise BadInput(f"{flag} {path}: {what}, which this command did not write; {FORCE_HINT}")


def check_output_file(path, flag: str, *, inputs: Iterable = (), own: Callable[[str], bool] | None = None,
                      force: bool = False) -> str:
    """Check, before any work and writing nothing, that ``path`` can become a file.

    It may exist as a file (it is replaced); it must not be a folder; its nearest existing
    ancestor must be a writable folder (missing folders are created when it is written).
    Unless ``force``, it must not be one of ``inputs``, nor an existing checkpoint, COCO
    annotation file or dataset file that ``own`` does not recognise as this command's output.

    Args:
        path: the output file.
        flag: names it in errors (``--out``).
        inputs: ``(flag, path)`` of each file or folder the command reads.
        own: says whether an existing file is this command's own kind of output (it may be replaced).
        force: the command's ``--force``: replace what the two rules above protect.

    Raises:
        BadInput: naming ``flag`` and the path.
    """
    path = _given(path, flag, "a file name")
    if os.path.isdir(path):
        raise BadInput(f"{flag} {path}: is a folder; give a file name such as {os.path.join(path, 'out')}")
    if os.path.lexists(path) and not os.path.isfile(path):
        raise BadInput(f"{flag} {path}: exists and is not a regular file")
    _check_ancestors(path, flag)  # a file is replaced by a rename: its folder must be writable
    if not force:
        _check_inputs(path, flag, inputs)
        _check_foreign(path, flag, own)
    return path


def check_output_folder(path, flag: str, *, inputs: Iterable = (), writes: tuple = (),
                        own: Callable[[str], bool] | None = None, force: bool = False) -> str:
    """Check, before any work and writing nothing, that ``path`` is or can become a folder.

    Unless ``force``: the folder is none of ``inputs``, writes (``writes``: the names the command
    writes in it) over none of them, and is not a dataset folder (or one of its folders)
    that ``own`` does not recognise as this command's output.

    Raises:
        BadInput: naming ``flag`` and the path.
    """
    path = _given(path, flag, "a folder")
    if os.path.lexists(path):
        if not os.path.isdir(path):
            raise BadInput(f"{flag} {path}: is a file, not a folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise BadInput(f"{flag} {path}: cannot write in it (permission denied)")
    else:
        _check_ancestors(path, flag)
    if not force:
        _check_inputs(path, flag, inputs, writes)
        _check_foreign(path, flag, own)
    return path
