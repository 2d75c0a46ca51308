"""One command runner, one exit-code table: every command's --help and one bad input through it."""

import importlib
import os
import re
import subprocess
import sys
import tomllib

import pytest

from support import one_error_line

from pipeline.core.base import runner
from pipeline.core.config.config import ConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# ---------------------------------------------------------------- the table

def _raises(exc):
    def main(argv):
        raise exc
    return main


@pytest.mark.parametrize("exc, code, line", [
    (runner.BadInput("--out x: is a folder"), 2, "error: --out x: is a folder"),
    (runner.MissingInput("checkpoint not found: a.pt"), 2, "error: checkpoint not found: a.pt"),
    (ConfigError("p.toml: render.samples: expected a finite number"), 2,
     "error: p.toml: render.samples: expected a finite number"),
    (runner.Failed("stage train failed with exit status 1"), 1, "error: stage train failed with exit status 1"),
    (OSError(28, "No space left on device", "out/x.png"), 1, "error: rendering failed: out/x.png: No space left on device"),
    (subprocess.CalledProcessError(3, ["pip", "install", "x"]), 1,
     "error: rendering failed: pip install x exited with status 3 (its output is above)"),
    (KeyboardInterrupt(), 130, "interrupted: rerun to resume"),
])
def test_each_outcome_has_its_code_and_one_line_without_a_traceback(capsys, exc, code, line):
    assert runner.run(_raises(exc), [], what="rendering", interrupted="rerun to resume") == code
    err = capsys.readouterr().err
    assert err.splitlines() == [line] and "Traceback" not in err


def test_a_bug_is_a_failure_with_its_traceback_and_one_closing_line(capsys):
    assert runner.run(_raises(KeyError("deep")), [], what="training") == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and err.splitlines()[-1] == "error: training failed: KeyError: 'deep'"


def test_return_values_and_exits_pass_through(capsys):
    assert runner.run(lambda argv: 1, []) == 1  # a check that found violations
    assert runner.run(lambda argv: {"result": 3}, []) == 0  # a command that returns its result
    assert runner.run(lambda argv: None, []) == 0
    assert runner.run(_raises(SystemExit(0)), []) == 0  # argparse's --help
    assert runner.run(_raises(SystemExit("error: no blender_ext.py")), []) == 1
    assert capsys.readouterr().err == "error: no blender_ext.py\n"


def test_argparse_usage_errors_are_one_bad_input_line(capsys):
    def main(argv):
        p = runner.ArgumentParser(prog="python -m x")
        p.add_argument("--opset", type=int, required=True)
        p.parse_args(argv)

    assert runner.run(main, ["--opset", "many"]) == 2
    assert one_error_line(capsys.readouterr().err) == (
        "error: argument --opset: invalid int value: 'many' (usage: python -m x --help)")
    assert runner.run(main, []) == 2
    assert "the following arguments are required: --opset" in one_error_line(capsys.readouterr().err)


def test_output_paths_are_checked_before_work_writing_nothing(tmp_path):
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir").mkdir()
    runner.check_output_file(tmp_path / "new" / "deeper" / "m.onnx", "--out")  # missing folders are fine
    runner.check_output_file(tmp_path / "file", "--out")  # an existing file is replaced
    runner.check_output_folder(tmp_path / "dir", "--out")
    runner.check_output_folder(tmp_path / "new" / "d", "--out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir", "file"]
    for check, path, message in [
        (runner.check_output_file, tmp_path / "dir", "is a folder; give a file name"),
        (runner.check_output_file, tmp_path / "file" / "m.onnx", f"{tmp_path / 'file'} is a file, not a folder"),
        (runner.check_output_file, tmp_path / "file" / "a" / "b", f"{tmp_path / 'file'} is a file, not a folder"),
        (runner.check_output_file, "", "--out: empty path"),
        (runner.check_output_folder, tmp_path / "file", "is a file, not a folder"),
        (runner.check_output_folder, tmp_path / "file" / "sub", "is a file, not a folder"),
        (runner.check_output_folder, "", "--out: empty path"),
    ]:
        with pytest.raises(runner.BadInput, match="^--out") as err:
            check(path, "--out")
        assert message in str(err.value)


# ---------------------------------------------------------------- every command

# (script or module, bad input argv, what the error line says). {f} is a plain file, {d} a folder.
COMMANDS = [
    ("pipeline/render.py", ["--preset", "{d}/none.toml", "--out", "{d}/o"], "none.toml: preset file not found"),
    ("pipeline.check", ["{d}/none"], "dataset folder not found"),
    ("pipeline.merge", ["{d}/m", "{d}/none"], "none: no config.toml"),
    ("pipeline.farm", ["--preset", "presets/quick.toml", "--out", "{d}/f", "--shards", "0"], "--shards: expected at least 1"),
    ("pipeline.convert", ["{d}/none", "--to", "vitaseg", "--out", "{d}/c"], "dataset folder not found"),
    ("pipeline.deps", ["--python-version", "3"], "--python-version: expected X.Y"),
    ("blender_addon.build", ["--out-dir", "{f}/dist"], "--out-dir {f}/dist: {f} is a file, not a folder"),
    ("blender_addon/preview_job.py", ["a", "b", "c", "d"], "usage: preview_job.py"),
    ("train.fit", ["--config", "{d}/none.toml"], "config file not found"),
    ("train.evaluate", ["--checkpoint", "{d}/none.pt", "--data", "{d}"], "checkpoint not found"),
    ("train.predict", ["--checkpoint", "{d}/none.pt", "--ann", "{f}", "--out", "{d}/p.json"], "checkpoint not found"),
    ("train.export", ["--checkpoint", "{d}/none.pt", "--out", "{d}/m.onnx"], "checkpoint not found"),
    ("train.experiment", ["--train-config", "{d}/none.toml", "--dataset", "{d}", "--out", "{d}/e"], "train config not found"),
    ("train.data.toy", ["--out", "{f}/toy"], "--out {f}/toy: {f} is a file, not a folder"),
]


def _entry_points() -> dict:
    """{command of the table: the name of its entry point's function} from pyproject.toml."""
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        scripts = tomllib.load(fh)["project"]["scripts"]
    assert all(name.startswith("amodal-") for name in scripts), scripts
    out = {}
    for target in scripts.values():
        module, func = target.split(":")
        out["pipeline/render.py" if module == "pipeline.cli" else module] = func
    return out


def _main(command):
    """The command's entry point (``main`` for the add-on's preview job, which Blender runs),
    as the runner runs it (in this process)."""
    if command == "pipeline/render.py":
        return importlib.import_module("pipeline.cli").main
    module = importlib.import_module(command[:-3].replace("/", ".") if command.endswith(".py") else command)
    return getattr(module, _entry_points().get(command, "main"))


def _argv(args, tmp_path):
    (tmp_path / "file").write_text("x")
    return [a.replace("{f}", str(tmp_path / "file")).replace("{d}", str(tmp_path)) for a in args]


def _cmd(command):
    return [sys.executable, command] if command.endswith(".py") else [sys.executable, "-m", command]


def test_every_command_of_the_project_is_in_the_table():
    """A new command (a module with a ``__main__`` block) must join the table, so it is tested."""
    found = set()
    for package in ("pipeline", "train", "blender_addon"):
        for dirpath, _, files in os.walk(os.path.join(ROOT, package)):
            for name in files:
                path = os.path.join(dirpath, name)
                if name.endswith(".py") and 'if __name__ == "__main__":' in open(path).read():
                    rel = os.path.relpath(path, ROOT)
                    found.add(rel if rel in ("pipeline/render.py", "blender_addon/preview_job.py")
                              else rel[:-3].replace(os.sep, "."))
    assert found == {c for c, _, _ in COMMANDS}


def test_each_command_is_an_entry_point_that_its_python_m_form_runs():
    """pyproject.toml's ``amodal-*`` commands: one per command but the add-on's preview job (which
    Blender runs), each the very function the command's ``__main__`` block exits with."""
    entries = _entry_points()
    assert set(entries) == {c for c, _, _ in COMMANDS} - {"blender_addon/preview_job.py"}
    for command, func in entries.items():
        path = os.path.join(ROOT, command if command.endswith(".py") else os.path.join(*command.split(".")) + ".py")
        block = open(path).read().split('if __name__ == "__main__":')[1]
        assert re.search(rf"(sys\.exit|raise SystemExit)\({func}\(\)\)\s*$", block), (command, block)
        if command == "pipeline/render.py":
            assert "from pipeline.cli import main" in block


@pytest.mark.parametrize("command, args, expected", COMMANDS, ids=[c for c, _, _ in COMMANDS])
def test_help_exits_0_and_a_bad_input_exits_2_in_one_line(command, args, expected, tmp_path, capsys):
    main = _main(command)
    assert runner.run(main, ["--help"]) == 0
    assert capsys.readouterr().out.strip()
    argv = _argv(args, tmp_path)
    assert runner.run(main, argv) == 2
    assert expected.replace("{f}", str(tmp_path / "file")) in one_error_line(capsys.readouterr().err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"], "a refused command wrote something"


def test_each_command_line_exits_through_the_runner(tmp_path):
    """The same bad inputs as processes: ``__main__`` returns the runner's code (in parallel). The
    trainer's commands each import torch (seconds of CPU): one runs as a process, the others'
    ``__main__`` blocks are read to end through the runner as that one's does."""
    procs = []
    for command, args, expected in COMMANDS:
        if command.startswith("train.") and command != "train.fit":
            path = os.path.join(ROOT, *command.split(".")) + ".py"
            assert open(path).read().split('if __name__ == "__main__":')[1].strip().startswith(
                "raise SystemExit(cli())"), command
            continue
        procs.append((command, expected, subprocess.Popen(_cmd(command) + _argv(args, tmp_path), cwd=ROOT,
                                                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
    for command, expected, proc in procs:
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 2, (command, err[-2000:])
        assert expected.replace("{f}", str(tmp_path / "file")) in one_error_line(err), command
