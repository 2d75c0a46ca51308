"""The pure core must import and work where Blender is absent."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_core_imports_with_bpy_and_mathutils_blocked():
    code = ("import sys; sys.modules['bpy'] = None; sys.modules['mathutils'] = None\n"
            "import pkgutil, importlib, pipeline.core as c\n"
            "mods = [importlib.import_module(m.name) for m in pkgutil.walk_packages(c.__path__, 'pipeline.core.')]\n"
            "from pipeline.core.config.config import SceneConfig\n"
            "from pipeline.core.scene.assets import build_library\n"
            "from pipeline.core.scene.sampling import sample_scene\n"
            "lib = build_library(SceneConfig().objects, 0, 'train')\n"
            "spec = sample_scene(SceneConfig(), lib, 1, 'train', 123)\n"
            "assert 'bpy' not in {m.__name__ for m in mods}\n"
            "print(len(mods), len(spec.objects))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    n_modules, n_objects = map(int, out.stdout.split())
    assert n_modules >= 10 and 15 <= n_objects <= 20
