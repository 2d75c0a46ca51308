"""Amodal Studio for Blender: design bin-picking scenes in the 3D Viewport and render amodal datasets.

Installed from the extension zip this package is the zip's root, with the pipeline and the
presets beside it (see ``_pipeline.py``); in the repository it is ``blender_addon`` next to
``pipeline``. The manifest (``blender_manifest.toml``) replaces ``bl_info``. Submodules are
imported by :func:`register`, so ``python -m blender_addon.build`` runs without ``bpy``.
"""


def _classes():
    from . import operators, panels, props

    return (*props.CLASSES, *operators.CLASSES, *panels.CLASSES)


def _on_load_pre(*_args):
    """Another file is being loaded: its jobs and the open dataset end with it."""
    from . import background, browser_state

    background.stop_all()
    browser_state.close()


def _on_load_post(*_args):
    """A file saved while a job ran carries its 'running' state: nothing runs in a freshly loaded file."""
    from . import background

    background.reset_states()


def register():
    import bpy
    from bpy.props import PointerProperty

    from . import props

    for cls in _classes():
        bpy.utils.register_class(cls)
    bpy.types.Scene.amodal_settings = PointerProperty(type=props.AMODAL_PG_settings, name="Amodal Studio settings")
    bpy.types.Scene.amodal_session = PointerProperty(type=props.AMODAL_PG_session, name="Amodal Studio session")
    bpy.types.WindowManager.amodal_job = PointerProperty(type=props.AMODAL_PG_job, name="Amodal Studio job")
    bpy.types.WindowManager.amodal_preview = PointerProperty(type=props.AMODAL_PG_job, name="Amodal Studio preview")
    bpy.app.handlers.load_pre.append(bpy.app.handlers.persistent(_on_load_pre))  # kept while files load
    bpy.app.handlers.load_post.append(bpy.app.handlers.persistent(_on_load_post))


def unregister():
    import bpy

    from . import background, browser_state

    for handlers, fn in ((bpy.app.handlers.load_pre, _on_load_pre), (bpy.app.handlers.load_post, _on_load_post)):
        if fn in handlers:
            handlers.remove(fn)
    background.stop_all()  # the running jobs' processes are stopped and reaped, their folders removed
    browser_state.close()
    del bpy.types.WindowManager.amodal_preview
    del bpy.types.WindowManager.amodal_job
    del bpy.types.Scene.amodal_session
    del bpy.types.Scene.amodal_settings
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
