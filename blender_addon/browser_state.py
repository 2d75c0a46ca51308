"""The dataset open in the dataset browser and its picture in an Image Editor.

The browse operators open a dataset and step through it, the panel draws its facts, and a
change of the shown image or layers (a property update in ``props.py``) redraws its picture:
all three share the state kept here. The dataset itself is read by ``browser.py`` (no bpy).
"""

from __future__ import annotations

from . import browser, overlay, preview

__all__ = ["browsed", "open_dataset", "close", "show_image"]

_OPEN: dict = {}  # "dataset": the open browser.Dataset


def browsed():
    """The dataset open in the browser, or None."""
    return _OPEN.get("dataset")


def open_dataset(path: str):
    """Open the dataset folder ``path`` in the browser (ValueError or OSError when it is none)."""
    ds = browser.open_dataset(path)
    _OPEN["dataset"] = ds
    return ds


def close() -> None:
    """Forget the open dataset (the add-on is unregistered, or another file is loaded)."""
    _OPEN.clear()


def show_image(context) -> bool:
    """Draw the browser's current image with the chosen layers into its Image Editor image."""
    ds = browsed()
    if ds is None:
        return False
    session = context.scene.amodal_session
    index = min(max(session.browse_index, 1), len(ds)) - 1
    layers = tuple(l for l in overlay.LAYERS if l in session.browse_layers)
    image = preview.set_image(preview.BROWSER_IMAGE, ds.picture(index, layers))
    preview.show_image(image, context.window.as_pointer() if context.window is not None else None)
    return True
