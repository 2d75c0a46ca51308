"""No import cycles in pipeline/ or train/: module-level and function-level imports alike.

A function-level import that only hides a cycle still ties the two modules together (one
cannot be read, moved or tested without the other), so every ``import`` statement counts,
wherever it sits. Edges to a package's ``__init__`` that Python adds implicitly are not
counted: the project's package files are empty or only gather names.
"""

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PACKAGES = ("pipeline", "train")


def _modules(packages) -> dict:
    """{dotted module name: file path} of every .py file under the packages."""
    out = {}
    for pkg in packages:
        for dirpath, dirs, files in os.walk(os.path.join(ROOT, pkg)):
            dirs[:] = [d for d in dirs if d != "__pycache__"]
            for name in files:
                if name.endswith(".py"):
                    path = os.path.join(dirpath, name)
                    dotted = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                    out[dotted.removesuffix(".__init__")] = path
    return out


def import_graph(packages) -> dict:
    """{module: set of the project modules it imports anywhere in its file}."""
    modules = _modules(packages)
    graph = {}
    for mod, path in modules.items():
        package = mod if path.endswith("__init__.py") else mod.rpartition(".")[0]
        with open(path, encoding="utf-8") as fh:
            tree = ast.parse(fh.read(), path)
        edges = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                edges |= {a.name for a in node.names if a.name in modules}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = package.split(".")
                    base = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                for a in node.names:  # `from pkg import mod` imports the module mod
                    target = f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                    if target in modules:
                        edges.add(target)
        edges.discard(mod)
        graph[mod] = edges
    return graph


def cycles(graph: dict) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_the_cycle_finder_sees_function_level_imports(tmp_path):
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert "pipeline.core.config.config" in import_graph(("pipeline",))["pipeline.core.folder.dataset"]
    # generate.py imports the Blender layer only inside functions: those edges count.
    assert "pipeline.blender.passes" in import_graph(("pipeline",))["pipeline.generate"]
    # train.fit imports the training engine only inside main: that edge counts too.
    assert "train.engine" in import_graph(("train",))["train.fit"]


def test_no_import_cycles():
    found = cycles(import_graph(PACKAGES))
    assert found == [], "import cycles (function-level imports count): " + "; ".join(" <-> ".join(c) for c in found)
