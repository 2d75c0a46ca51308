"""Operators: each calls the pipeline functions the batch command calls, and holds no pipeline logic."""

from __future__ import annotations

import os
import shlex
import shutil
import tempfile

import bpy
from bpy.props import BoolProperty, StringProperty
from bpy.types import Operator

from . import jobs, overlay, preview, props
from ._pipeline import ROOT, pipeline, render_script

config = pipeline("core.config")

__all__ = ["CLASSES", "active_job", "stop_active_job", "draw_statusbar"]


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


class AMODAL_OT_load_preset(Operator):
    """Load a preset into the settings; an unknown key or a bad value is an error that names it"""

    bl_idname = "amodal.load_preset"
    bl_label = "Load Preset"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Preset", subtype="FILE_PATH", options={"SKIP_SAVE"})
    filter_glob: StringProperty(default="*.toml", options={"HIDDEN"})

    def invoke(self, context, event):
        if self.filepath:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            path = _abspath(self.filepath)
            cfg = config.load_preset(path)
        except config.ConfigError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _settings(context).from_config(cfg)
        if path in props.bundled_presets():
            _session(context).preset = path
        self.report({"INFO"}, f"Loaded preset {self.filepath}")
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
            pipeline("core.writer").atomic_write(path, text.encode("utf-8"))
        except OSError as exc:
            self.report({"ERROR"}, f"cannot write {path}: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Saved preset {path}")
        return {"FINISHED"}


class AMODAL_OT_build_scene(Operator):
    """Build the bin and drop the objects in this scene: the chosen image of the dataset, exactly as the batch \
command builds it"""

    bl_idname = "amodal.build_scene"
    bl_label = "Build Scene"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            cls.poll_message_set("No scene to build in")
            return False
        if context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object Mode to build the scene")
            return False
        return True

    def execute(self, context):
        cfg = _config(self, context)
        if cfg is None:
            return {"CANCELLED"}
        planned = pipeline("core.plan").plan_images(cfg)
        index = _session(context).preview_image
        if index > len(planned):
            self.report({"ERROR"}, f"image {index} does not exist: the settings make {len(planned)} images "
                                   "(output num_train + num_val)")
            return {"CANCELLED"}
        job = planned[index - 1]
        libraries = pipeline("generate").load_libraries(cfg)
        _, built, settle = pipeline("generate").build_and_drop(cfg, libraries, job, context.scene)
        preview.forget()
        self.report({"INFO"}, f"Built {job.split} image {job.image_id}: {len(built.objects)} objects, settled in "
                              f"{settle.frames} frames, {len(settle.removed)} left the bin"
                              + ("" if settle.settled else " (frame limit reached before they settled)"))
        return {"FINISHED"}


class AMODAL_OT_render_preview(Operator):
    """Render the built scene with its masks; show the image and an overlay of visible (tint), occluded \
(stripes) and amodal (outline) masks in an Image Editor"""

    bl_idname = "amodal.render_preview"
    bl_label = "Render Preview"

    @classmethod
    def poll(cls, context):
        if context.scene is None or preview.built_collection(context.scene) is None:
            cls.poll_message_set("Build the scene first (Build Scene)")
            return False
        if context.scene.camera is None:
            cls.poll_message_set("The scene has no camera: press Build Scene again")
            return False
        return True

    def execute(self, context):
        cfg = _config(self, context)
        if cfg is None:
            return {"CANCELLED"}
        scene = context.scene
        try:
            built = preview.find_built_scene(scene)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        passes = pipeline("blender.passes")
        with preview.only_built_rendered(scene, built) as hidden:
            rgb, ids, _depth = passes.render_photoreal(built, cfg.render)
            keys, amodal = passes.render_amodal(built, cfg.render)
        masks = pipeline("core.masks").derive_masks(ids, amodal, keys)
        result = preview.PreviewResult(scene.name, rgb, ids, list(keys), masks, overlay.compose_overlay(rgb, masks))
        preview.set_image(preview.RGB_IMAGE, rgb)
        image = preview.set_image(preview.OVERLAY_IMAGE, result.overlay)
        preview.remember(result)
        shown = preview.show_in_image_editor(context, image)
        note = f"; {len(hidden)} objects outside the Amodal Studio collection left out, as in a batch render" \
            if hidden else ""
        where = "" if shown else f" (images '{preview.RGB_IMAGE}' and '{preview.OVERLAY_IMAGE}')"
        self.report({"INFO"}, f"Preview: {result.summary()}{where}{note}")
        return {"FINISHED"}


_ACTIVE: dict = {}  # "job": the running DatasetJob, "tmp": its temporary preset folder


def active_job():
    """The running DatasetJob, or None."""
    job = _ACTIVE.get("job")
    return job if job is not None and job.running else None


def stop_active_job() -> None:
    """Cancel a running job (unregistering the add-on must not leave a render behind)."""
    job = _ACTIVE.get("job")
    if job is not None and job.running:
        job.cancel()
        job.poll()


def draw_statusbar(self, context):
    """Progress in Blender's status bar, visible from every workspace while a job runs."""
    st = context.window_manager.amodal_job
    if st.running:
        self.layout.progress(factor=st.progress, type="BAR", text=f"Amodal Studio: {st.status}")


def _redraw(context) -> None:
    for win in context.window_manager.windows:
        for area in win.screen.areas:
            if area.type in ("VIEW_3D", "STATUSBAR"):
                area.tag_redraw()


class AMODAL_OT_generate_dataset(Operator):
    """Render the dataset into the output folder in a background Blender running the batch command; Blender \
stays usable meanwhile, and finished images are kept if it stops"""

    bl_idname = "amodal.generate_dataset"
    bl_label = "Generate Dataset"

    @classmethod
    def poll(cls, context):
        if active_job() is not None:
            cls.poll_message_set("A dataset is being rendered: wait for it or Cancel it")
            return False
        if context.scene is None or not _session(context).output_dir.strip():
            cls.poll_message_set("Choose an output folder first")
            return False
        return True

    def execute(self, context):
        cfg = _config(self, context)
        if cfg is None:
            return {"CANCELLED"}
        try:
            out_dir = _abspath(_session(context).output_dir.strip())
        except config.ConfigError as exc:
            self.report({"ERROR"}, f"Output folder: {exc}")
            return {"CANCELLED"}
        tmp = tempfile.mkdtemp(prefix="amodal_studio_")
        preset = os.path.join(tmp, "panel_preset.toml")
        with open(preset, "w", encoding="utf-8") as fh:
            fh.write(config.dump_toml(cfg, header="Written by the Amodal Studio panel for Generate Dataset."))
        argv = jobs.dataset_command(render_script(), preset, out_dir, blender=bpy.app.binary_path or None)
        try:
            job = jobs.DatasetJob(argv, cwd=ROOT)
        except OSError as exc:
            shutil.rmtree(tmp)
            self.report({"ERROR"}, f"cannot start {argv[0]}: {exc}")
            return {"CANCELLED"}
        _ACTIVE.update(job=job, tmp=tmp)
        st = context.window_manager.amodal_job
        st.running, st.failed, st.done, st.total, st.progress = True, False, 0, 0, 0.0
        st.status, st.command = job.status_line(), shlex.join(argv)
        print(f"Amodal Studio: {st.command}", flush=True)
        bpy.types.STATUSBAR_HT_header.append(draw_statusbar)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        job = _ACTIVE["job"]
        for line in job.poll():
            print(f"[amodal] {line}", flush=True)
        st = context.window_manager.amodal_job
        st.done, st.total, st.progress, st.status = job.done, job.total, job.fraction, job.status_line()
        _redraw(context)
        if job.running:
            return {"PASS_THROUGH"}
        self._finish(context)
        if job.state == "done":
            self.report({"INFO"}, f"Amodal Studio: {st.status}")
            return {"FINISHED"}
        st.failed = job.state == "failed"
        self.report({"ERROR"} if st.failed else {"WARNING"}, f"Generate Dataset: {st.status}")
        return {"CANCELLED"}

    def cancel(self, context):
        stop_active_job()
        self._finish(context)

    def _finish(self, context) -> None:
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.amodal_job.running = False
        bpy.types.STATUSBAR_HT_header.remove(draw_statusbar)
        tmp = _ACTIVE.pop("tmp", None)
        if tmp and os.path.isdir(tmp):
            shutil.rmtree(tmp)
        _redraw(context)


class AMODAL_OT_cancel_dataset(Operator):
    """Stop the background dataset render; finished images are kept and Generate Dataset resumes"""

    bl_idname = "amodal.cancel_dataset"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        if active_job() is None:
            cls.poll_message_set("No dataset is being rendered")
            return False
        return True

    def execute(self, context):
        stop_active_job()
        return {"FINISHED"}


CLASSES = (AMODAL_OT_load_preset, AMODAL_OT_save_preset, AMODAL_OT_build_scene, AMODAL_OT_render_preview,
           AMODAL_OT_generate_dataset, AMODAL_OT_cancel_dataset)
