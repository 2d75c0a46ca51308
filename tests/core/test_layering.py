"""pipeline/core's stages import one way, and none imports Blender.

The core is one sub-package per stage of the data flow, in ``ORDER`` (documented in
``pipeline/core/__init__.py`` and the README's Layout). A module may import its own stage and
the stages before it, never a later one. Every ``import`` statement counts, at module level or
inside a function: a function-level import that goes the wrong way still ties the earlier
stage to the later one. No module names ``bpy`` or ``mathutils`` in any import.
"""

import ast
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CORE = os.path.join(ROOT, "pipeline", "core")
ORDER = ("base", "camera", "config", "scene", "sensors", "annotation", "targets", "folder", "checks",
         "formats", "run")
BLENDER = ("bpy", "mathutils")


def core_files(core: str) -> dict:
    """{path relative to core, with /: file path} of every .py file under ``core``."""
    out = {}
    for dirpath, dirs, files in os.walk(core):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(dirpath, name)
                out[os.path.relpath(path, core).replace(os.sep, "/")] = path
    return out


def imports(rel: str, path: str) -> list[tuple[int, str]]:
    """(line, absolute dotted name) of every name the file imports, relative imports resolved
    against ``pipeline.core`` (the file is ``pipeline/core/<rel>``)."""
    package = ["pipeline", "core"] + rel.split("/")[:-1]
    with open(path, encoding="utf-8") as fh:
        tree = ast.parse(fh.read(), path)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            parts = package[:len(package) - node.level + 1] if node.level else []
            base = ".".join(parts + ([node.module] if node.module else []))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names]
    return out


def stage_of(rel: str) -> str:
    """The stage a file belongs to ('' for pipeline/core/__init__.py)."""
    return rel.split("/")[0] if "/" in rel else ""


def against_the_order(core: str) -> list[str]:
    """Each import from a later stage, or from pipeline outside the core, as 'file:line imports name'."""
    found = []
    for rel, path in core_files(core).items():
        stage = stage_of(rel)
        if not stage:
            continue
        for line, name in imports(rel, path):
            parts = name.split(".")
            if parts[0] != "pipeline":
                continue
            target = parts[2] if parts[:2] == ["pipeline", "core"] and len(parts) > 2 else None
            if target not in ORDER:
                found.append(f"{rel}:{line} imports {name} (not a stage of the core)")
            elif ORDER.index(target) > ORDER.index(stage):
                found.append(f"{rel}:{line} imports {name} ({target} comes after {stage})")
    return found


def blender_imports(core: str) -> list[str]:
    return [f"{rel}:{line} imports {name}" for rel, path in core_files(core).items()
            for line, name in imports(rel, path) if name.split(".")[0] in BLENDER]


def test_every_core_module_sits_in_a_declared_stage():
    files = core_files(CORE)
    loose = sorted(rel for rel in files if "/" not in rel and rel != "__init__.py")
    assert loose == [], f"modules directly in pipeline/core (put each in one of {ORDER}): {loose}"
    stages = {stage_of(rel) for rel in files} - {""}
    assert stages == set(ORDER), f"stage folders {sorted(stages)} != the declared {ORDER}"
    missing = [s for s in ORDER if f"{s}/__init__.py" not in files]
    assert missing == [], f"stages without __init__.py: {missing}"


def test_the_docs_list_the_stages_in_order():
    with open(os.path.join(CORE, "__init__.py"), encoding="utf-8") as fh:
        doc = ast.get_docstring(ast.parse(fh.read()))
    assert tuple(re.findall(r"^\d+\. ``(\w+)``", doc, flags=re.M)) == ORDER
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as fh:
        readme = fh.read()
    table = readme.split("| `pipeline/core/` | modules |", 1)[1].split("\n\n", 1)[0]
    assert tuple(re.findall(r"^\| `(\w+)/` \|", table, flags=re.M)) == ORDER


def test_stages_import_one_way():
    found = against_the_order(CORE)
    assert found == [], "imports against the stage order " + " < ".join(ORDER) + ":\n" + "\n".join(found)


def test_the_core_never_imports_blender():
    found = blender_imports(CORE)
    assert found == [], "the bpy-free core imports Blender:\n" + "\n".join(found)


def test_the_checks_see_a_back_edge_and_a_blender_import(tmp_path):
    for stage in ("base", "checks"):
        (tmp_path / stage).mkdir()
        (tmp_path / stage / "__init__.py").write_text("")
    (tmp_path / "base" / "bad.py").write_text(
        "def f():\n"
        "    from ..checks.checks import check_dataset\n"   # relative, function level
        "    import pipeline.core.run.resume\n"             # absolute
        "    from pipeline import generate\n"               # above the core
        "    from mathutils import Vector\n")
    (tmp_path / "checks" / "ok.py").write_text("from ..base import runner\nfrom . import pictures\n"
                                               "from pipeline.core.base.fileio import read_json\n")
    assert against_the_order(str(tmp_path)) == [
        "base/bad.py:2 imports pipeline.core.checks.checks.check_dataset (checks comes after base)",
        "base/bad.py:3 imports pipeline.core.run.resume (run comes after base)",
        "base/bad.py:4 imports pipeline.generate (not a stage of the core)"]
    assert blender_imports(str(tmp_path)) == ["base/bad.py:5 imports mathutils.Vector"]


def test_the_package_build_finds_every_stage():
    """pyproject.toml's package discovery picks up each stage, so an installed copy has them all."""
    import tomllib

    from setuptools import find_packages

    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        include = tomllib.load(fh)["tool"]["setuptools"]["packages"]["find"]["include"]
    found = set(find_packages(ROOT, include=include))
    assert {f"pipeline.core.{stage}" for stage in ORDER} <= found, sorted(found)
