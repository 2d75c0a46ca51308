"""Shader node trees for the core's MaterialSpec, and the amodal AOV material."""

from __future__ import annotations

import bpy
import numpy as np

__all__ = ["make_material", "make_amodal_material", "make_print_coverage_material", "UV_LAYER", "COLOR_ATTRIBUTE"]

UV_LAYER = "UVMap"
COLOR_ATTRIBUTE = "Col"


def empty_node_tree(block) -> tuple:
    """(nodes, links) of a material's or world's node tree, emptied; Blender before 5.0 needs
    ``use_nodes`` switched on first (5.0 always uses nodes)."""
    if bpy.app.version < (5, 0, 0):
        block.use_nodes = True
    block.node_tree.nodes.clear()
    return block.node_tree.nodes, block.node_tree.links


def _principled(nodes, color, metallic, roughness, transmission=0.0, ior=1.45):
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    bsdf.inputs["Metallic"].default_value = metallic
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["IOR"].default_value = ior
    # Blender 4.0 renamed "Transmission" to "Transmission Weight".
    key = "Transmission Weight" if "Transmission Weight" in bsdf.inputs else "Transmission"
    bsdf.inputs[key].default_value = transmission
    return bsdf


def _times_test(nodes, links, factor, socket, op: str, edge: float):
    """The socket of ``factor`` times (``socket`` ``op`` ``edge``), ``op`` a Math node's
    comparison (GREATER_THAN, LESS_THAN): 0 where the test fails."""
    test = nodes.new("ShaderNodeMath")
    test.operation = op
    links.new(socket, test.inputs[0])
    test.inputs[1].default_value = edge
    both = nodes.new("ShaderNodeMath")
    both.operation = "MULTIPLY"
    links.new(factor, both.inputs[0])
    links.new(test.outputs[0], both.inputs[1])
    return both.outputs[0]


def _print_texture(nodes, name: str, rgba, extension: str):
    """An Image Texture node of a print's RGBA pixels (straight alpha, linear interpolation)."""
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = _image(name, rgba, True, pack=False)
    tex.image.alpha_mode = "STRAIGHT"
    tex.extension = extension
    tex.interpolation = "Linear"
    return tex


def _label_factor(nodes, links, label, name: str):
    """(colour socket, factor socket) of a label: its image through the mesh's UVs, and
    where it covers the surface (the image's alpha where 0 <= v <= 1; u repeats)."""
    uv = nodes.new("ShaderNodeUVMap")
    uv.uv_map = UV_LAYER
    tex = _print_texture(nodes, f"{name}_label", label.rgba, "REPEAT")
    links.new(uv.outputs["UV"], tex.inputs["Vector"])
    xyz = nodes.new("ShaderNodeSeparateXYZ")
    links.new(uv.outputs["UV"], xyz.inputs[0])
    factor = tex.outputs["Alpha"]
    for op, edge in (("GREATER_THAN", 0.0), ("LESS_THAN", 1.0)):
        factor = _times_test(nodes, links, factor, xyz.outputs["Y"], op, edge)
    return tex.outputs["Color"], factor


def _top_factor(nodes, links, label, name: str):
    """(colour socket, factor socket) of a label's lid or cap print: its disc image laid flat
    on object x and y, where the surface faces up (object normal z > 0.9) above ``top_z``."""
    coord = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.vector_type = "POINT"
    k = 1.0 / (2.0 * label.top_radius)
    mapping.inputs["Scale"].default_value = (k, k, 0.0)
    mapping.inputs["Location"].default_value = (0.5, 0.5, 0.0)
    links.new(coord.outputs["Object"], mapping.inputs["Vector"])
    tex = _print_texture(nodes, f"{name}_top", label.top, "CLIP")
    links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
    position, normal = nodes.new("ShaderNodeSeparateXYZ"), nodes.new("ShaderNodeSeparateXYZ")
    links.new(coord.outputs["Object"], position.inputs[0])
    links.new(coord.outputs["Normal"], normal.inputs[0])
    factor = tex.outputs["Alpha"]
    for socket, edge in ((normal.outputs["Z"], 0.9), (position.outputs["Z"], label.top_z)):
        factor = _times_test(nodes, links, factor, socket, "GREATER_THAN", edge)
    return tex.outputs["Color"], factor


def _print_over(nodes, links, shader, colour, factor, label):
    """A print shader (base colour from ``colour``) mixed over ``shader`` by ``factor``."""
    ink = _principled(nodes, (1.0, 1.0, 1.0), label.metallic, label.roughness)
    links.new(colour, ink.inputs["Base Color"])
    mix = nodes.new("ShaderNodeMixShader")
    links.new(factor, mix.inputs["Fac"])
    links.new(shader.outputs[0], mix.inputs[1])
    links.new(ink.outputs[0], mix.inputs[2])
    return mix


def make_print_coverage_material(spec, name: str) -> bpy.types.Material:
    """An emission of 1 where ``spec``'s label covers the surface and 0 elsewhere: rendered
    flat, it shows which pixels carry print (``benchmarks/print.py``)."""
    mat = bpy.data.materials.new(name)
    nodes, links = empty_node_tree(mat)
    out = nodes.new("ShaderNodeOutputMaterial")
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    emit.inputs["Strength"].default_value = 0.0
    label = getattr(spec, "label", None)
    if label is not None:
        _, factor = _label_factor(nodes, links, label, name)
        if label.top is not None:  # the two prints never overlap: their sum is the coverage
            add = nodes.new("ShaderNodeMath")
            add.operation = "ADD"
            add.use_clamp = True
            links.new(factor, add.inputs[0])
            links.new(_top_factor(nodes, links, label, name)[1], add.inputs[1])
            factor = add.outputs[0]
        links.new(factor, emit.inputs["Strength"])
    links.new(emit.outputs[0], out.inputs["Surface"])
    return mat


def make_material(spec, name: str) -> bpy.types.Material:
    """A Principled material with the spec's label printed over it through the mesh's UVs
    (layer ``UV_LAYER``) and its bands painted over both in object-space z.

    ``pattern_scale`` (1/m) drives a noise print on every band, and on the base colour of
    cardboard, wood and a full jar's or bottle's opaque content, as pipeline.core.scene.materials
    documents; the label is printed clean.

    Args:
        spec: pipeline.core.scene.materials.MaterialSpec; with ``spec.own`` set, the mesh file's
            own look (see :func:`_own_material`).
    """
    if getattr(spec, "own", None) is not None:
        return _own_material(spec.own, name)
    mat = bpy.data.materials.new(name)
    nodes, links = empty_node_tree(mat)
    out = nodes.new("ShaderNodeOutputMaterial")
    noise = None
    if spec.pattern_scale > 0:
        noise = nodes.new("ShaderNodeTexNoise")
        noise.inputs["Scale"].default_value = spec.pattern_scale
        coord = nodes.new("ShaderNodeTexCoord")
        links.new(coord.outputs["Object"], noise.inputs["Vector"])
    shader = _principled(nodes, spec.base_color, spec.metallic, spec.roughness, spec.transmission, spec.ior)
    if noise is not None and (spec.kind in ("cardboard", "wood") or spec.filled):
        _print_colour(nodes, links, noise, shader, spec.base_color)
    label = getattr(spec, "label", None)
    if label is not None:
        shader = _print_over(nodes, links, shader, *_label_factor(nodes, links, label, name), label)
    if spec.bands:
        coord = nodes.new("ShaderNodeTexCoord")
        xyz = nodes.new("ShaderNodeSeparateXYZ")
        links.new(coord.outputs["Object"], xyz.inputs[0])
        for band in spec.bands:
            band_shader = _principled(nodes, band.color, band.metallic, band.roughness)
            if noise is not None:
                _print_colour(nodes, links, noise, band_shader, band.color)
            above = nodes.new("ShaderNodeMath")
            above.operation = "GREATER_THAN"
            below = nodes.new("ShaderNodeMath")
            below.operation = "LESS_THAN"
            both = nodes.new("ShaderNodeMath")
            both.operation = "MULTIPLY"
            links.new(xyz.outputs["Z"], above.inputs[0])
            above.inputs[1].default_value = band.z_lo
            links.new(xyz.outputs["Z"], below.inputs[0])
            below.inputs[1].default_value = band.z_hi
            links.new(above.outputs[0], both.inputs[0])
            links.new(below.outputs[0], both.inputs[1])
            mix = nodes.new("ShaderNodeMixShader")
            links.new(both.outputs[0], mix.inputs["Fac"])
            links.new(shader.outputs[0], mix.inputs[1])
            links.new(band_shader.outputs[0], mix.inputs[2])
            shader = mix
    if label is not None and label.top is not None:  # over the lid's or cap's band
        shader = _print_over(nodes, links, shader, *_top_factor(nodes, links, label, name), label)
    links.new(shader.outputs[0], out.inputs["Surface"])
    return mat


_IMAGES: dict = {}  # (id, shape, checksum, colour) of a texture array -> its Blender image's name


def _image(name: str, pixels: np.ndarray, color: bool, pack: bool = True) -> bpy.types.Image:
    """A Blender image from (H, W, 4) uint8 rows top-first (Blender stores bottom-first).

    Instances of one model share one image per scene (clear_scene purges it with the scene).
    ``pack`` keeps the pixels in a saved .blend; the labels skip it (PNG-compressing a label
    costs about a second, each scene) and Build Scene packs them (``scene.pack_generated_images``).
    """
    key = (id(pixels), pixels.shape, int(pixels[::17, ::13].sum()), color)
    known = bpy.data.images.get(_IMAGES.get(key, ""))
    if known is not None:
        return known
    h, w = pixels.shape[:2]
    img = bpy.data.images.new(name, w, h, alpha=True)
    img.colorspace_settings.name = "sRGB" if color else "Non-Color"
    img.pixels.foreach_set((pixels[::-1].astype(np.float32) / 255.0).ravel())
    if pack:
        img.pack()  # survives saving the artist's file; the pixels exist nowhere else
    _IMAGES[key] = img.name
    return img


def _own_material(look, name: str) -> bpy.types.Material:
    """A Principled material from a file's own look (pipeline.core.scene.looks.SurfaceLook).

    Base colour = factor x texture (UV map ``UV_LAYER``) or x vertex colours (attribute
    ``COLOR_ATTRIBUTE``); glTF's metallic-roughness texture feeds metallic (blue) and
    roughness (green) times their factors; a normal map goes through a tangent-space
    Normal Map node.
    """
    mat = bpy.data.materials.new(name)
    nodes, links = empty_node_tree(mat)
    out = nodes.new("ShaderNodeOutputMaterial")
    bsdf = _principled(nodes, look.base_color[:3], look.metallic, look.roughness)
    uv = None
    if look.uv is not None:
        uv = nodes.new("ShaderNodeUVMap")
        uv.uv_map = UV_LAYER

    def texture(pixels, color, tag):
        node = nodes.new("ShaderNodeTexImage")
        node.image = _image(f"{name}_{tag}", pixels, color)
        links.new(uv.outputs["UV"], node.inputs["Vector"])
        return node

    def times_factor(socket, factor):
        if all(abs(c - 1.0) < 1e-6 for c in factor[:3]):
            return socket
        mix = nodes.new("ShaderNodeVectorMath")
        mix.operation = "MULTIPLY"
        mix.inputs[1].default_value = tuple(factor[:3])
        links.new(socket, mix.inputs[0])
        return mix.outputs[0]

    colour = None
    if look.base_color_texture is not None and uv is not None:
        colour = texture(look.base_color_texture, True, "base").outputs["Color"]
    elif look.vertex_colors is not None:
        attr = nodes.new("ShaderNodeVertexColor")
        attr.layer_name = COLOR_ATTRIBUTE
        colour = attr.outputs["Color"]
    if colour is not None:
        links.new(times_factor(colour, look.base_color), bsdf.inputs["Base Color"])
    if look.metallic_roughness_texture is not None and uv is not None:
        sep = nodes.new("ShaderNodeSeparateColor")
        links.new(texture(look.metallic_roughness_texture, False, "mr").outputs["Color"], sep.inputs["Color"])
        for channel, socket, factor in (("Green", "Roughness", look.roughness), ("Blue", "Metallic", look.metallic)):
            mul = nodes.new("ShaderNodeMath")
            mul.operation = "MULTIPLY"
            mul.inputs[1].default_value = factor
            links.new(sep.outputs[channel], mul.inputs[0])
            links.new(mul.outputs[0], bsdf.inputs[socket])
    if look.normal_texture is not None and uv is not None:
        nmap = nodes.new("ShaderNodeNormalMap")
        nmap.uv_map = UV_LAYER
        links.new(texture(look.normal_texture, False, "normal").outputs["Color"], nmap.inputs["Color"])
        links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    links.new(bsdf.outputs[0], out.inputs["Surface"])
    return mat


def _print_colour(nodes, links, noise, bsdf, color) -> None:
    """Vary a BSDF's base colour with the noise, like printing or cardboard fibres."""
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (*[c * 0.6 for c in color], 1.0)
    ramp.color_ramp.elements[1].color = (*[min(1.0, c * 1.25 + 0.05) for c in color], 1.0)
    links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])


def make_amodal_material(aov_name: str) -> bpy.types.Material:
    """Fully transparent surface that adds 1 to AOV ``aov_name`` at every crossing.

    A camera ray passes through every object, so object k's AOV is non-zero exactly where
    its silhouette is, whatever lies in front (REFERENCE.md section 7).
    """
    mat = bpy.data.materials.new(f"amodal_{aov_name}")
    nodes, links = empty_node_tree(mat)
    out = nodes.new("ShaderNodeOutputMaterial")
    transparent = nodes.new("ShaderNodeBsdfTransparent")
    transparent.inputs["Color"].default_value = (1, 1, 1, 1)
    aov = nodes.new("ShaderNodeOutputAOV")
    # The AOV node's name property is aov_name in 4.x and 5.x.
    aov.aov_name = aov_name
    aov.inputs["Value"].default_value = 1.0
    links.new(transparent.outputs[0], out.inputs["Surface"])
    return mat
