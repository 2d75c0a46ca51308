"""The sidebar tab "Amodal" in the 3D Viewport: actions on top, one sub-panel per preset section."""

from __future__ import annotations

from bpy.types import Panel

from . import preview
from .props import FIELDS, SECTIONS

__all__ = ["CLASSES", "draw_section"]


class _Sidebar:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Amodal"


class VIEW3D_PT_amodal_studio(_Sidebar, Panel):
    """Design bin scenes and render amodal datasets with the batch pipeline"""

    bl_label = "Amodal Studio"

    def draw(self, context):
        layout = self.layout
        session, wm = context.scene.amodal_session, context.window_manager
        st, pst = wm.amodal_job, wm.amodal_preview
        out = context.scene.amodal_settings.output

        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(session, "preview_image", text="Image")
        split = "train" if session.preview_image <= out.num_train else "val"
        row.label(text=f"({split})" if session.preview_image <= out.num_train + out.num_val else "(none)")
        col.operator("amodal.build_scene", icon="PHYSICS")
        if pst.running:
            col.progress(factor=pst.progress, type="BAR", text=pst.status)
            col.operator("amodal.cancel_preview", icon="CANCEL")
        else:
            col.operator("amodal.render_preview", icon="RENDER_STILL")
        col.operator("amodal.remove_scene", icon="TRASH")
        last = preview.last_preview()
        if pst.failed and pst.status:
            col.label(text=pst.status, icon="ERROR")
        elif last is not None:
            col.label(text=last.summary(), icon="INFO")

        layout.separator()
        col = layout.column(align=True)
        col.label(text="Output folder")
        col.prop(session, "output_dir", text="")
        if st.running:
            col.progress(factor=st.progress, type="BAR", text=st.status)
            col.operator("amodal.cancel_dataset", icon="CANCEL")
        else:
            col.operator("amodal.generate_dataset", icon="RENDER_ANIMATION")
            if st.status:
                col.label(text=st.status, icon="ERROR" if st.failed else "INFO")


class VIEW3D_PT_amodal_browser(_Sidebar, Panel):
    """Step through an exported dataset: images with visible, occluded and amodal masks, and per-object facts"""

    bl_label = "Dataset Browser"
    bl_parent_id = "VIEW3D_PT_amodal_studio"

    def draw(self, context):
        from . import operators

        layout, session = self.layout, context.scene.amodal_session
        col = layout.column(align=True)
        col.label(text="Dataset folder")
        row = col.row(align=True)
        row.prop(session, "browse_dir", text="")
        row.operator("amodal.browse_open", text="Open", icon="FILEBROWSER").directory = session.browse_dir
        ds = operators.browsed()
        if ds is None:
            return
        row = layout.row(align=True)
        row.operator("amodal.browse_step", text="", icon="TRIA_LEFT").step = -1
        row.prop(session, "browse_index", text=f"Image (of {len(ds)})")
        row.operator("amodal.browse_step", text="", icon="TRIA_RIGHT").step = 1
        layout.row(align=True).prop(session, "browse_layers", expand=True)
        index = min(max(session.browse_index, 1), len(ds)) - 1
        layout.label(text=ds.title(index), icon="IMAGE_DATA")
        box = layout.box()
        col = box.column(align=True)
        for cells in [("Id", "Category", "Occluded", "Occluders")] + [
                (str(i.id), i.category,
                 "-" if i.occlusion_rate != i.occlusion_rate else f"{100 * i.occlusion_rate:.0f} %",
                 ", ".join(str(o) for o in i.occluders) or "none") for i in ds.instances(index)]:
            row = col.row(align=True)
            for text in cells:
                row.label(text=text)


def draw_section(layout, pg, section: str) -> None:
    """One row per field of ``section``: label on the left, widget (or min and max) on the right."""
    for f in FIELDS:
        if f.section != section:
            continue
        if f.kind == "set":
            layout.label(text=f.label)
            grid = layout.grid_flow(columns=3, even_columns=True, align=True)
            for choice in f.choices:
                grid.prop_enum(pg, f.key, choice)
            continue
        if f.kind in ("range", "int_range"):
            # Full width, with the bounds named outside the fields (a narrow field drops its own text).
            col = layout.column(align=True)
            col.label(text=f.label)
            row = col.row(align=True)
            row.label(text="Min")
            row.prop(pg, f.key, index=0, text="")
            row.label(text="Max")
            row.prop(pg, f.key, index=1, text="")
            continue
        split = layout.split(factor=0.5)
        split.label(text=f.label)
        split.prop(pg, f.key, text="")


class VIEW3D_PT_amodal_preset(_Sidebar, Panel):
    """Choose, load and save presets"""

    bl_label = "Preset"
    bl_parent_id = "VIEW3D_PT_amodal_studio"

    def draw(self, context):
        session = context.scene.amodal_session
        row = self.layout.row(align=True)
        row.prop(session, "preset", text="")
        row.operator("amodal.load_preset", text="Load", icon="IMPORT").filepath = session.preset
        row = self.layout.row(align=True)
        row.operator("amodal.load_preset", text="Open...", icon="FILEBROWSER")
        row.operator("amodal.save_preset", text="Save As...", icon="EXPORT")


def _section_panel(section: str, label: str, closed: bool) -> type:
    def draw(self, context):
        draw_section(self.layout, getattr(context.scene.amodal_settings, section), section)
    return type(f"VIEW3D_PT_amodal_{section}", (_Sidebar, Panel), {
        "__module__": __name__,
        "__doc__": f"The [{section}] section of the preset",
        "bl_label": label,
        "bl_parent_id": "VIEW3D_PT_amodal_studio",
        "bl_options": {"DEFAULT_CLOSED"} if closed else set(),
        "draw": draw,
    })


SECTION_PANELS = tuple(_section_panel(s, label, closed) for s, label, closed in (
    ("objects", "Objects", False), ("bin", "Bin", True), ("physics", "Physics", True), ("camera", "Camera", True),
    ("lighting", "Lighting", True), ("render", "Render", True), ("output", "Output", False)))

CLASSES = (VIEW3D_PT_amodal_studio, VIEW3D_PT_amodal_browser, VIEW3D_PT_amodal_preset, *SECTION_PANELS)
if {p.bl_label.lower() for p in SECTION_PANELS} != set(SECTIONS):
    raise RuntimeError("every config section needs a sub-panel")
