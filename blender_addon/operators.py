"""Operators: each calls the pipeline functions the batch command calls, and holds no pipeline logic."""

from __future__ import annotations

import functools
import os
import shutil
import tempfile

import bpy
from bpy.props import BoolProperty, StringProperty
from bpy.types import Operator

from . import background, browser_state, jobs, preview, props, studio
from ._pipeline import ROOT, pipeline, render_script

config = pipeline("core.config.config")

__all__ = ["CLASSES"]


def _settings(context):
    return context.scene.amodal_settings


def _session(context):
    return context.scene.amodal_session


def _config(op, context):
    """The panel's SceneConfig, or None after reporting what is wrong."""
    try:
        return _settings(context).to_config()
    except config.ConfigError as exc:
        op.report({"ERROR"}, str(exc))
        return None


def _abspath(path: str) -> str:
    """``path`` made absolute: ``//`` is the .blend file's folder, any other relative path Blender's cwd.

    Absolute because the background job runs in another folder (the repository root).
    """
    if path.startswith("//") and not bpy.data.filepath:
        raise config.ConfigError(f"{path!r} is relative to the .blend file, which is not saved yet; "
                                 "save it or choose an absolute folder")
    return os.path.abspath(bpy.path.abspath(path))


class _OpensFile:
    """An operator on one file: run at once when ``filepath`` is given (a script, a test), else
    open the file browser first."""

    def invoke(self, context, event):
        if self.filepath:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


class AMODAL_OT_load_preset(_OpensFile, Operator):
    """Load a preset into the settings; an unknown key or a bad value is an error that names it"""

    bl_idname = "amodal.load_preset"
    bl_label = "Load Preset"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Preset", subtype="FILE_PATH", options={"SKIP_SAVE"})
    filter_glob: StringProperty(default="*.toml", options={"HIDDEN"})

    def execute(self, context):
        try:
            path = _abspath(self.filepath)
            cfg = config.load_preset(path)
        except config.ConfigError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _settings(context).from_config(cfg)
        props.show_preset(_session(context), path)
        self.report({"INFO"}, f"Loaded preset {self.filepath}")
        return {"FINISHED"}


class AMODAL_OT_occlusion_like(_OpensFile, Operator):
    """Aim at the occlusion distribution of an amodal annotation file or folder (this project's export, \
COCOA, KINS, UOAIS, BOP, a converted folder): sets the occlusion target from it, as --occlusion-like does"""

    bl_idname = "amodal.occlusion_like"
    bl_label = "Target Like a File"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Annotations", subtype="FILE_PATH", options={"SKIP_SAVE"})
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        like = pipeline("core.targets.occlusion_like")
        pg = _settings(context).occlusion
        try:
            path = _abspath(self.filepath)
            src = like.distribution_from_file(path, tuple(pg.edges), what="Target Like a File")
        except config.ConfigError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        pg.target = tuple(round(x, 6) for x in src.shares)
        pg.like = path
        self.report({"INFO"}, f"Occlusion target: {src.describe()}")
        return {"FINISHED"}


class AMODAL_OT_save_preset(Operator):
    """Save the settings as a preset: the batch command run with it renders what this panel shows"""

    bl_idname = "amodal.save_preset"
    bl_label = "Save Preset"

    filepath: StringProperty(name="Preset", subtype="FILE_PATH", options={"SKIP_SAVE"})
    check_existing: BoolProperty(default=True, options={"HIDDEN"})
    filter_glob: StringProperty(default="*.toml", options={"HIDDEN"})

    def invoke(self, context, event):
        if not self.filepath:
            self.filepath = "//amodal_preset.toml" if bpy.data.filepath else "amodal_preset.toml"
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        cfg = _config(self, context)
        if cfg is None:
            return {"CANCELLED"}
        try:
            path = _abspath(self.filepath)
        except config.ConfigError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if not path.endswith(".toml"):
            path += ".toml"
        text = config.dump_toml(cfg, header=f"Saved from the Amodal Studio panel (Blender {bpy.app.version_string}).\n"
                                            f"Render it: python pipeline/render.py --preset {os.path.basename(path)} "
                                            "--out DIR")
        try:
            pipeline("core.base.fileio").atomic_write(path, text.encode("utf-8"))
        except OSError as exc:
            self.report({"ERROR"}, f"cannot write {path}: {exc}")
            return {"CANCELLED"}
        props.show_preset(_session(context), path)
        self.report({"INFO"}, f"Saved preset {path}")
        return {"FINISHED"}


class AMODAL_OT_build_scene(Operator):
    """Build the bin and drop the objects in the add-on's own scene "Amodal Studio" (your scenes stay as they \
are): the chosen image of the dataset, exactly as the batch command builds it"""

    bl_idname = "amodal.build_scene"
    bl_label = "Build Scene"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            return _refused(cls, "No scene to build in")
        if context.mode != "OBJECT":
            return _refused(cls, "Switch to Object Mode to build the scene")
        return _unless_preview_running(cls)

    def execute(self, context):
        cfg = _config(self, context)
        if cfg is None:
            return {"CANCELLED"}
        planned = pipeline("core.scene.plan").plan_images(cfg)
        index = _session(context).preview_image
        if index > len(planned):
            self.report({"ERROR"}, f"image {index} does not exist: the settings make {len(planned)} images "
                                   "(output num_train + num_val)")
            return {"CANCELLED"}
        job = planned[index - 1]
        source = context.scene
        scene_mod = pipeline("blender.scene")
        libraries = pipeline("generate").load_libraries(cfg)
        target = studio.ensure_studio(source)
        if target is not source:
            studio.copy_settings(source, target)
        before = scene_mod.id_pointers()
        try:
            _, built, settle = pipeline("generate").build_and_drop(cfg, libraries, job, target, pack_images=True)
        finally:
            scene_mod.tag_new_ids(before)  # whatever the drop added (e.g. its rigid-body group) is ours too
        target[studio.IMAGE_TAG] = job.image_id
        preview.forget()
        studio.show_studio(context, target)
        studio.frame_built_scene(context, built)
        self.report({"INFO"}, f"Built {job.split} image {job.image_id} in scene '{target.name}': "
                              f"{len(built.objects)} objects, settled in {settle.frames} frames, "
                              f"{len(settle.removed)} left the bin"
                              + ("" if settle.settled else " (frame limit reached before they settled)"))
        return {"FINISHED"}


class AMODAL_OT_remove_scene(Operator):
    """Delete the "Amodal Studio" scene and everything Build Scene and Render Preview made, and go back to \
your scene"""

    bl_idname = "amodal.remove_scene"
    bl_label = "Remove Built Scene"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if studio.find_studio() is None:
            return _refused(cls, "Nothing built yet")
        return _unless_preview_running(cls)

    def execute(self, context):
        try:
            n = studio.remove_studio(context)
        except RuntimeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        preview.forget()
        self.report({"INFO"}, f"Removed the Amodal Studio scene ({n} data-blocks it had made)")
        return {"FINISHED"}


def _refused(cls, why: str) -> bool:
    """For an operator's poll: False, with ``why`` as the greyed-out button's tooltip."""
    cls.poll_message_set(why)
    return False


def _unless_preview_running(cls) -> bool:
    """For an operator's poll, after its own refusals: True, unless a preview renders now (then
    False, with the tooltip saying so)."""
    if background.running(background.PREVIEW) is None:
        return True
    return _refused(cls, "A preview is rendering: wait for it or Cancel it")


class _BackgroundJob:
    """Start a job in another process and return; background.py follows it (panel, status bar, Cancel).

    Subclasses set ``kind`` (a background.Kind) and define ``start``, which returns a
    background.Run (``_launch`` makes it) or None after reporting why not. Without a UI
    (``blender -b``, the ``bpy`` module) the operator waits for the job instead, so scripts and
    tests run the same process.
    """

    kind: background.Kind
    wait_s = 3600.0

    def execute(self, context):
        run = self.start(context)
        if run is None:
            return {"CANCELLED"}
        background.start(run)
        if not bpy.app.background:
            self.report({"INFO"}, f"{self.kind.title}: started in the background")
            return {"FINISHED"}
        message = background.wait(run, self.wait_s)
        st = background.state(self.kind)
        if st.failed or run.job.state != "done":
            self.report({"ERROR"} if st.failed else {"WARNING"}, f"{self.kind.title}: {message}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"{self.kind.title}: {message}")
        return {"FINISHED"}

    def _launch(self, job_class, argv: list, tmp: str, finished) -> background.Run | None:
        """For ``start``: the Run of a new ``job_class(argv)`` process whose files are in ``tmp``,
        ``finished`` its result; None after reporting that it could not start (``tmp`` removed)."""
        try:
            job = job_class(argv, cwd=ROOT)
        except OSError as exc:
            shutil.rmtree(tmp)
            self.report({"ERROR"}, f"cannot start {argv[0]}: {exc}")
            return None
        return background.Run(self.kind, job, tmp, finished)


class AMODAL_OT_render_preview(_BackgroundJob, Operator):
    """Render the built scene with its masks in a background Blender (this one stays usable), then show the \
image with its visible (tint), occluded (hatching over what hides it) and amodal (outline) masks in an Image \
Editor"""

    bl_idname = "amodal.render_preview"
    bl_label = "Render Preview"
    kind = background.PREVIEW

    @classmethod
    def poll(cls, context):
        scene = studio.find_studio()
        if scene is None or preview.built_collection(scene) is None:
            return _refused(cls, "Build the scene first (Build Scene)")
        if scene.camera is None:
            return _refused(cls, "The scene has no camera: press Build Scene again")
        return _unless_preview_running(cls)

    def start(self, context):
        cfg = _config(self, context)
        if cfg is None:
            return None
        scene = studio.find_studio()
        try:
            preview.find_built_scene(scene)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return None
        tmp = tempfile.mkdtemp(prefix="amodal_preview_")
        blend, preset = os.path.join(tmp, "scene.blend"), os.path.join(tmp, "preset.toml")
        with open(preset, "w", encoding="utf-8") as fh:
            fh.write(config.dump_toml(cfg, header="Written by the Amodal Studio panel for Render Preview."))
        # Only the add-on's scene and what it uses: the artist's data stays out of the copy.
        bpy.data.libraries.write(blend, {scene}, path_remap="ABSOLUTE", compress=False)
        npz = os.path.join(tmp, "preview.npz")
        script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "preview_job.py")
        argv = jobs.preview_command(script, blend, preset, npz, blender=bpy.app.binary_path or None)
        window = context.window.as_pointer() if context.window is not None else None
        return self._launch(jobs.PreviewJob, argv, tmp, functools.partial(preview.show_rendered, npz, window))


class _CancelJob:
    """Stop the background job of ``kind``; the button is greyed out, saying ``idle``, when none runs."""

    kind: background.Kind
    idle: str

    @classmethod
    def poll(cls, context):
        if background.running(cls.kind) is None:
            return _refused(cls, cls.idle)
        return True

    def execute(self, context):
        background.cancel(self.kind)
        return {"FINISHED"}


class AMODAL_OT_cancel_preview(_CancelJob, Operator):
    """Stop the background preview render"""

    bl_idname = "amodal.cancel_preview"
    bl_label = "Cancel Preview"
    kind, idle = background.PREVIEW, "No preview is being rendered"


class AMODAL_OT_generate_dataset(_BackgroundJob, Operator):
    """Render the dataset into the output folder in a background Blender running the batch command; Blender \
stays usable meanwhile, and finished images are kept if it stops"""

    bl_idname = "amodal.generate_dataset"
    bl_label = "Generate Dataset"
    kind = background.DATASET
    wait_s = 7 * 24 * 3600.0

    @classmethod
    def poll(cls, context):
        if background.running(background.DATASET) is not None:
            return _refused(cls, "A dataset is being rendered: wait for it or Cancel it")
        if context.scene is None or not _session(context).output_dir.strip():
            return _refused(cls, "Choose an output folder first")
        return True

    def start(self, context):
        cfg = _config(self, context)
        if cfg is None:
            return None
        try:
            out_dir = _abspath(_session(context).output_dir.strip())
        except config.ConfigError as exc:
            self.report({"ERROR"}, f"Output folder: {exc}")
            return None
        tmp = tempfile.mkdtemp(prefix="amodal_studio_")
        preset = os.path.join(tmp, "panel_preset.toml")
        with open(preset, "w", encoding="utf-8") as fh:
            fh.write(config.dump_toml(cfg, header="Written by the Amodal Studio panel for Generate Dataset."))
        argv = jobs.dataset_command(render_script(), preset, out_dir, blender=bpy.app.binary_path or None)
        finished = functools.partial(_dataset_finished, context.scene.name, out_dir)
        return self._launch(jobs.DatasetJob, argv, tmp, finished)


def _dataset_finished(scene_name: str, out_dir: str, job) -> str:
    """Generate Dataset's result: the browser's folder is the new dataset unless one was chosen."""
    scene = bpy.data.scenes.get(scene_name)
    if scene is not None and not scene.amodal_session.browse_dir:
        scene.amodal_session.browse_dir = out_dir
    return job.status_line()


class AMODAL_OT_cancel_dataset(_CancelJob, Operator):
    """Stop the background dataset render; finished images are kept and Generate Dataset resumes"""

    bl_idname = "amodal.cancel_dataset"
    bl_label = "Cancel"
    kind, idle = background.DATASET, "No dataset is being rendered"


class AMODAL_OT_browse_open(Operator):
    """Open an exported dataset folder in the browser: step through its images with their masks"""

    bl_idname = "amodal.browse_open"
    bl_label = "Open Dataset"

    directory: StringProperty(name="Dataset folder", subtype="DIR_PATH", options={"SKIP_SAVE"})

    def invoke(self, context, event):
        if self.directory:
            return self.execute(context)
        if _session(context).browse_dir:
            self.directory = _session(context).browse_dir
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            path = _abspath(self.directory or _session(context).browse_dir)
            ds = browser_state.open_dataset(path)
        except (ValueError, OSError, config.ConfigError) as exc:
            self.report({"ERROR"}, f"Dataset browser: {exc}")
            return {"CANCELLED"}
        session = _session(context)
        if self.directory and self.directory != session.browse_dir:
            session.browse_dir = self.directory  # the field keeps the path as given (relative stays relative)
        session.browse_index = 1
        browser_state.show_image(context)
        self.report({"INFO"}, f"Opened {path}: {len(ds)} images")
        return {"FINISHED"}


class AMODAL_OT_browse_step(Operator):
    """Show the previous or next image of the open dataset"""

    bl_idname = "amodal.browse_step"
    bl_label = "Step"

    step: bpy.props.IntProperty(name="Step", default=1, description="Images to move forward (negative: back)")

    @classmethod
    def poll(cls, context):
        if browser_state.browsed() is None:
            return _refused(cls, "Open a dataset folder first")
        return True

    def execute(self, context):
        session, n = _session(context), len(browser_state.browsed())
        session.browse_index = (session.browse_index - 1 + self.step) % n + 1
        browser_state.show_image(context)
        return {"FINISHED"}


CLASSES = (AMODAL_OT_load_preset, AMODAL_OT_occlusion_like, AMODAL_OT_save_preset, AMODAL_OT_build_scene, AMODAL_OT_remove_scene,
           AMODAL_OT_render_preview, AMODAL_OT_cancel_preview, AMODAL_OT_generate_dataset,
           AMODAL_OT_cancel_dataset, AMODAL_OT_browse_open, AMODAL_OT_browse_step)
