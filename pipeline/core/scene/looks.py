"""A mesh file's own appearance as plain arrays: textures, PBR factors, vertex colours.

The core reads what trimesh found in the file (an OBJ's MTL, a glTF's PBR material, a
PLY's vertex colours) into a :class:`SurfaceLook`; the Blender layer
(``pipeline/blender/materials.py``) only turns it into nodes. Keeping the extraction here
means it is tested without Blender, and the per-vertex arrays stay aligned with the
asset's mesh, which is what the exported ``meshes/*.ply`` hold.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import struct
import urllib.parse
from dataclasses import dataclass

import numpy as np

__all__ = ["SurfaceLook", "extract_look", "missing_material_files", "undecodable_gltf_texture", "srgb_to_linear_array"]


def srgb_to_linear_array(c: np.ndarray) -> np.ndarray:
    """sRGB display values (0-1) to linear, element-wise (IEC 61966-2-1)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@dataclass(frozen=True, eq=False)
class SurfaceLook:
    """What a mesh file says about its surface.

    Attributes:
        source: the mesh file it came from.
        base_color: linear RGBA factor, 0-1 (multiplies the texture or vertex colours).
        metallic: 0-1 factor (multiplies the metallic-roughness texture's blue channel).
        roughness: 0-1 factor (multiplies its green channel).
        uv: (V, 2) float32 texture coordinates per mesh vertex, origin bottom-left, or None.
        base_color_texture: (H, W, 4) uint8 sRGB image, row 0 at the top, or None.
        metallic_roughness_texture: (H, W, 4) uint8 linear (glTF: G roughness, B metallic), or None.
        normal_texture: (H, W, 4) uint8 tangent-space normal map, or None.
        vertex_colors: (V, 4) float32 linear RGBA per mesh vertex, or None.
    """

    source: str
    base_color: tuple = (0.8, 0.8, 0.8, 1.0)
    metallic: float = 0.0
    roughness: float = 0.5
    uv: np.ndarray | None = None
    base_color_texture: np.ndarray | None = None
    metallic_roughness_texture: np.ndarray | None = None
    normal_texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None

    @property
    def kind(self) -> str:
        """The material kind for annotations and density: ``metal`` or ``own``."""
        return "metal" if self.metallic >= 0.5 else "own"

    def subset(self, vertex_index: np.ndarray) -> "SurfaceLook":
        """The same look for a mesh whose vertex i is this look's vertex ``vertex_index[i]``."""
        return SurfaceLook(self.source, self.base_color, self.metallic, self.roughness,
                           None if self.uv is None else self.uv[vertex_index],
                           self.base_color_texture, self.metallic_roughness_texture, self.normal_texture,
                           None if self.vertex_colors is None else self.vertex_colors[vertex_index])


def _image(img) -> np.ndarray | None:
    if img is None:
        return None
    return np.asarray(img.convert("RGBA"), dtype=np.uint8).copy()


def _factor(value, default, size):
    """A trimesh colour or scalar factor (uint8 0-255 or float 0-1) as floats."""
    if value is None:
        return default
    a = np.asarray(value, dtype=np.float64).ravel()
    if np.issubdtype(np.asarray(value).dtype, np.integer) or a.max(initial=0) > 1.0:
        a = a / 255.0
    if size == 1:
        return float(np.clip(a[0], 0.0, 1.0))
    a = np.concatenate([a, [1.0] * (4 - len(a))])[:4] if len(a) < 4 else a[:4]
    return tuple(float(x) for x in np.clip(a, 0.0, 1.0))


def extract_look(mesh, source: str) -> tuple[SurfaceLook | None, str]:
    """The file's own look from a trimesh mesh as loaded (before any vertex reordering).

    Returns:
        (look, note): ``look`` is None when the file carries none or its texture does not
        decode (as for a missing texture, the object then gets a random look); ``note`` says
        what was dropped (a texture without texture coordinates, one that does not decode), else "".
    """
    visual = getattr(mesh, "visual", None)
    n = len(mesh.vertices)
    if visual is None:
        return None, ""
    kind = getattr(visual, "kind", None)
    if kind in ("vertex", "face") and visual.__class__.__name__ == "ColorVisuals":
        colors = np.asarray(visual.vertex_colors, dtype=np.float64)
        if colors.shape != (n, 4):
            return None, ""
        rgba = np.concatenate([srgb_to_linear_array(colors[:, :3] / 255.0), colors[:, 3:] / 255.0], axis=1)
        return SurfaceLook(source, (1.0, 1.0, 1.0, 1.0), 0.0, 0.5, vertex_colors=rgba.astype(np.float32)), ""
    material = getattr(visual, "material", None)
    if material is None:
        return None, ""
    if hasattr(material, "to_pbr") and not hasattr(material, "baseColorTexture"):
        material = material.to_pbr()
    base = _factor(getattr(material, "baseColorFactor", None), (1.0, 1.0, 1.0, 1.0), 4)
    metallic = _factor(getattr(material, "metallicFactor", None), 0.0, 1)
    roughness = _factor(getattr(material, "roughnessFactor", None), 0.5, 1)
    uv = getattr(visual, "uv", None)
    try:  # trimesh opens images lazily: a truncated or corrupt texture fails only here
        textures = {k: _image(getattr(material, a, None)) for k, a in (
            ("base_color_texture", "baseColorTexture"), ("metallic_roughness_texture", "metallicRoughnessTexture"),
            ("normal_texture", "normalTexture"))}
    except Exception as exc:  # Pillow raises OSError, SyntaxError, ValueError... for damaged image data
        return None, f"its texture does not decode as an image ({type(exc).__name__}: {exc}); it gets a random look"
    note = ""
    if uv is None or len(uv) != n or not np.all(np.isfinite(uv)):
        if any(t is not None for t in textures.values()):
            note = "its texture has no texture coordinates and is left out"
        textures = dict.fromkeys(textures)
        uv = None
    else:
        uv = np.asarray(uv, dtype=np.float32)[:, :2].copy()
    return SurfaceLook(source, base, metallic, roughness, uv, **textures), note


_MTLLIB = re.compile(rb"^\s*mtllib\s+(.+?)\s*$", re.M)
_MAPS = re.compile(r"^\s*(map_Kd|map_Ka|map_Ks|map_Bump|bump|map_d|norm|map_Pr|map_Pm)\s+(.+?)\s*$", re.M)


def _undecodable(path) -> str:
    """Why Pillow cannot decode the image file at ``path`` (a name or a binary stream), or ""
    when it decodes whole."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im.load()
    except UnidentifiedImageError:
        return "not an image format Pillow reads"
    except Exception as exc:  # truncated or corrupt data: Pillow raises OSError, SyntaxError, ValueError...
        return f"{type(exc).__name__}: {exc}"
    return ""


def missing_material_files(obj_path: str) -> str:
    """For an OBJ file: a sentence naming its missing .mtl or a texture that is missing or does
    not decode, or "" when all are there and whole.

    trimesh (like most readers) silently falls back to no material when the library or a
    map is missing, and to no texture when a map's bytes are not an image; this reads the
    file's own ``mtllib`` and ``map_*`` statements and decodes every map.
    """
    folder = os.path.dirname(obj_path)
    with open(obj_path, "rb") as fh:
        libs = [m.decode("utf-8", "replace") for m in _MTLLIB.findall(fh.read())]
    if not libs:
        return "has no material library (no mtllib line, no .mtl)"
    for lib in libs:
        path = os.path.join(folder, lib)
        if not os.path.isfile(path):
            return f"names the material library {lib}, which is not there"
        with open(path, encoding="utf-8", errors="replace") as fh:
            text = fh.read()
        for _, value in _MAPS.findall(text):
            name = value.split()[-1]  # options such as -bm 1.0 come before the file name
            texture = os.path.join(os.path.dirname(path), name)
            if not os.path.isfile(texture):
                return f"uses the texture {name} (in {lib}), which is not there"
            why = _undecodable(texture)
            if why:
                return f"uses the texture {name} (in {lib}), which does not decode as an image ({why})"
    return ""


def _gltf_document(path: str) -> tuple[dict, bytes | None]:
    """(JSON document, GLB binary chunk or None) of a .gltf or .glb file; ValueError when the
    container itself is malformed (trimesh has read the geometry by then, so rarely)."""
    with open(path, "rb") as fh:
        data = fh.read()
    if not data.startswith(b"glTF"):
        return json.loads(data.decode("utf-8")), None
    doc, binary, at = None, None, 12
    while at + 8 <= len(data):
        length, kind = struct.unpack_from("<II", data, at)
        chunk = data[at + 8:at + 8 + length]
        if kind == 0x4E4F534A:  # "JSON"
            doc = json.loads(chunk.decode("utf-8"))
        elif kind == 0x004E4942 and binary is None:  # "BIN\0"
            binary = chunk
        at += 8 + length
    if doc is None:
        raise ValueError("the GLB has no JSON chunk")
    return doc, binary


def _gltf_image_bytes(doc: dict, binary: bytes | None, image: dict, folder: str) -> bytes:
    """The encoded bytes of one glTF image: from a buffer view, a data: URI or a file beside."""
    if "bufferView" in image:
        view = doc["bufferViews"][image["bufferView"]]
        buffer = doc["buffers"][view.get("buffer", 0)]
        if "uri" in buffer:
            blob = _gltf_uri_bytes(buffer["uri"], folder)
        elif binary is not None:
            blob = binary
        else:
            raise ValueError("its buffer has no data")
        start = view.get("byteOffset", 0)
        return blob[start:start + view["byteLength"]]
    return _gltf_uri_bytes(image["uri"], folder)


def _gltf_uri_bytes(uri: str, folder: str) -> bytes:
    if uri.startswith("data:"):
        return base64.b64decode(uri.split(",", 1)[1], validate=False)
    with open(os.path.join(folder, urllib.parse.unquote(uri)), "rb") as fh:
        return fh.read()


def undecodable_gltf_texture(path: str) -> str:
    """For a .gltf or .glb file: a sentence naming a texture image that is missing or does not
    decode, or "" when every texture's image decodes whole.

    trimesh drops such an image without a word and keeps the material's factors, so the
    object would render plain white where the file's author painted it; this decodes every
    image a texture uses.
    """
    try:
        doc, binary = _gltf_document(path)
    except (ValueError, UnicodeDecodeError, struct.error) as exc:
        return f"has a glTF container that does not parse ({exc})"
    images = doc.get("images", [])
    used = sorted({t["source"] for t in doc.get("textures", []) if isinstance(t.get("source"), int)})
    for k in used:
        image = images[k] if k < len(images) else {}
        uri = image.get("uri", "")
        name = image.get("name") or (uri if uri and not uri.startswith("data:") else f"embedded image {k}")
        try:
            blob = _gltf_image_bytes(doc, binary, image, os.path.dirname(path))
        except FileNotFoundError:
            return f"uses the texture {name}, which is not there"
        except (KeyError, IndexError, ValueError, OSError) as exc:
            return f"uses the texture {name}, whose data cannot be found in the file ({type(exc).__name__}: {exc})"
        why = _undecodable(io.BytesIO(blob))
        if why:
            return f"uses the texture {name}, which does not decode as an image ({why})"
    return ""
