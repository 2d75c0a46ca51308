"""Run inside a real Blender after the extension is enabled: Generate Dataset's command line, to the end.

Usage: blender -b --python-expr <enable> --python real_blender_generate.py -- OUT_DIR RESULT_JSON [batch flags]
Writes {"state", "returncode", "argv", "lines", "done", "total"} to RESULT_JSON.
"""

import importlib
import json
import os
import sys

import bpy

out_dir, result_path, *extra = sys.argv[sys.argv.index("--") + 1:]
addon = importlib.import_module("bl_ext.user_default.amodal_studio")
jobs, where = addon.jobs, addon._pipeline
assert where.BUNDLED, f"the add-on at {addon.__file__} does not carry its pipeline"
argv = jobs.dataset_command(where.render_script(), os.path.join(where.presets_dir(), "quick.toml"), out_dir,
                            extra=extra, blender=bpy.app.binary_path)
job = jobs.DatasetJob(argv, cwd=where.ROOT)
job.wait(timeout=400)
if job.running:
    job.cancel()
with open(result_path, "w") as fh:
    json.dump({"state": job.state, "returncode": job.returncode, "argv": argv, "lines": job.lines,
               "done": job.done, "total": job.total}, fh, indent=1)
