"""Cycles' settings for a render: how many samples and which denoiser, and everything else the
image depends on.

Two parts, because they depend on different things. The sampling (samples, adaptive
stopping, denoiser) depends on the build and the device: a Blender without OpenImageDenoise
and no OptiX GPU renders the preset's fallback sampling instead. ``photoreal_sampling``
decides it once, as a ``Sampling``, and ``configure_sampling`` writes it. The look (sampling
pattern, bounces, clamps, caustics, glossy filter, pixel filter, the world's importance map,
the passes) depends on the preset alone; ``configure_look`` writes it, for a render and for
a built scene's F12 render alike. Every value is set, never inherited: Blender's defaults
differ between 4.2 and 5.0, and between a new scene and the factory start-up one.
"""

from __future__ import annotations

from dataclasses import dataclass

from .colour import configure_colour
from .device import denoiser_available, gpu_backend, pick_device
from .scene import MADE_TAG

__all__ = ["Sampling", "ONE_SAMPLE", "photoreal_sampling", "configure_sampling", "configure_look",
           "configure_photoreal", "use_sampling_pattern"]


@dataclass(frozen=True)
class Sampling:
    """How a render samples.

    Attributes:
        samples: samples per pixel (the most, with adaptive stopping).
        adaptive_threshold: Cycles' adaptive-sampling noise threshold; 0 = every pixel gets every sample.
        adaptive_min_samples: samples before adaptive stopping may stop a pixel; 0 = Cycles' choice.
        denoiser: 'OPENIMAGEDENOISE', 'OPTIX' or None (undenoised).
    """

    samples: int
    adaptive_threshold: float = 0.0
    adaptive_min_samples: int = 0
    denoiser: str | None = None


ONE_SAMPLE = Sampling(1)  # the annotation renders' (and a per-object pass's)

_NOTED = set()  # notes already printed, once per process


def _note_once(key: str, text: str) -> None:
    if key not in _NOTED:
        print(text, flush=True)
        _NOTED.add(key)


def _denoiser(render_cfg) -> str | None:
    """The denoiser a denoised render gets: OpenImageDenoise where the build has it, else
    OptiX's when rendering on an OptiX GPU, else None (the fallback sampling renders instead)."""
    if denoiser_available():
        return "OPENIMAGEDENOISE"
    if pick_device(render_cfg.device) == "GPU" and gpu_backend() == "OPTIX":
        return "OPTIX"
    return None


def photoreal_sampling(render_cfg) -> Sampling:
    """The sampling the photoreal render uses with this build: the preset's, or its fallback.

    A build without OpenImageDenoise (Debian's Blender, for one) and no OptiX GPU gets the
    preset's fallback sampling instead (``render.fallback_samples``, undenoised, Cycles'
    automatic minimum), which benchmarks/render_quality.py measured to reach about the
    denoised image's quality; it says so once.
    """
    r = render_cfg
    if not r.denoise:
        return Sampling(r.samples, r.adaptive_threshold, r.adaptive_min_samples, None)
    name = _denoiser(r)
    if name is None:
        _note_once("oidn", f"note: this Blender build has no OpenImageDenoise; rendering {r.fallback_samples} "
                           f"samples, adaptive threshold {r.fallback_adaptive_threshold:g}, undenoised instead of "
                           f"{r.samples} denoised (render.fallback_samples: about the same quality, slower)")
        return Sampling(r.fallback_samples, r.fallback_adaptive_threshold, 0, None)
    if name == "OPTIX":
        _note_once("optix", "note: this Blender build has no OpenImageDenoise; denoising with OptiX on the GPU")
    return Sampling(r.samples, r.adaptive_threshold, r.adaptive_min_samples, name)


_DENOISE_PASSES = {"albedo_normal": "RGB_ALBEDO_NORMAL", "albedo": "RGB_ALBEDO", "none": "RGB"}


def configure_sampling(scene, render_cfg, sampling: Sampling, seed: int = 0) -> None:
    """Cycles on the preset's device, sampling as ``sampling`` says, with noise seed ``seed``.

    Every image samples with one noise pattern (seed 0) unless a caller asks otherwise: the
    quality benchmark gives its reference another seed.
    """
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = pick_device(render_cfg.device)
    c.samples = sampling.samples
    c.use_adaptive_sampling = sampling.adaptive_threshold > 0
    if c.use_adaptive_sampling:
        c.adaptive_threshold = sampling.adaptive_threshold
        c.adaptive_min_samples = min(sampling.adaptive_min_samples, sampling.samples)
    c.use_denoising = sampling.denoiser is not None
    if c.use_denoising:
        c.denoiser = sampling.denoiser
        c.denoising_input_passes = _DENOISE_PASSES[render_cfg.denoise_passes]
        c.denoising_prefilter = render_cfg.denoise_prefilter.upper()
        if hasattr(c, "denoising_quality"):  # 4.1+
            c.denoising_quality = render_cfg.denoise_quality.upper()
        if hasattr(c, "denoising_use_gpu"):  # denoise on the GPU that renders
            c.denoising_use_gpu = c.device == "GPU"
    c.seed = seed
    # Cycles' light threshold, set rather than inherited (its default in 4.2-5.0): a light sample
    # dimmer than it is dropped at random and the kept ones lifted to it (the IR views set 0).
    c.light_sampling_threshold = 0.01
    scene.render.threads_mode = "FIXED" if render_cfg.threads else "AUTO"
    if render_cfg.threads:
        scene.render.threads = render_cfg.threads


_PATTERNS = {"blue_noise": "BLUE_NOISE", "tabulated_sobol": "TABULATED_SOBOL"}


def use_sampling_pattern(scene, pattern: str) -> None:
    """Give ``scene`` Cycles' sampling pattern ``pattern`` (``render.sampling_pattern``).

    Blue noise spreads each pixel's error as fine-grained noise, which OpenImageDenoise
    removes better than tabulated Sobol's clumps at few samples (docs/scale.md). A Blender
    without blue noise (before 4.2) renders tabulated Sobol, and says so once.
    """
    c = getattr(scene, "cycles", None)  # None where the Cycles add-on is off
    if c is None or not hasattr(c, "sampling_pattern"):
        return
    try:
        c.sampling_pattern = _PATTERNS[pattern]
    except TypeError:  # this Blender has no such pattern
        _note_once("pattern", f"note: this Blender build has no {pattern} sampling pattern; rendering tabulated "
                              f"Sobol (render.sampling_pattern)")
        try:
            c.sampling_pattern = "TABULATED_SOBOL"
        except TypeError:  # a Blender whose patterns have other names: its own
            pass


def configure_look(scene, render_cfg) -> None:
    """Everything but the sampling that the photoreal image depends on: the sampling pattern,
    light paths (bounces, light tree, clamps, caustics, glossy filter, path guiding), the film
    and pixel filter, the pipeline's world's importance map, the passes it writes (depth,
    Object Index) and the colour management (``colour.configure_colour``). Device-independent, so Build Scene writes it too (an F12 render of the
    built scene then renders as the pipeline does)."""
    scene.render.engine = "CYCLES"
    c = scene.cycles
    use_sampling_pattern(scene, render_cfg.sampling_pattern)
    c.use_light_tree = render_cfg.light_tree
    c.sample_clamp_indirect = render_cfg.clamp_indirect
    c.sample_clamp_direct = 0.0
    c.caustics_reflective = c.caustics_refractive = render_cfg.caustics
    c.blur_glossy = render_cfg.filter_glossy
    if hasattr(c, "use_guiding"):  # 3.4+, CPU only (Cycles ignores it on a GPU)
        c.use_guiding = render_cfg.path_guiding
    c.max_bounces = render_cfg.max_bounces
    c.transparent_max_bounces = max(8, render_cfg.max_bounces)
    scene.render.film_transparent = False
    scene.render.filter_size = 1.5
    world = scene.world
    if world is not None and world.get(MADE_TAG):  # the pipeline's own HDRI world, never an artist's
        world.cycles.sample_map_resolution = render_cfg.world_map_px
    vl = scene.view_layers[0]
    vl.use_pass_z = True
    vl.use_pass_object_index = True
    configure_colour(scene, render_cfg)


def configure_photoreal(scene, render_cfg, sampling: Sampling | None = None, seed: int = 0) -> None:
    """The photoreal image's settings: ``configure_look`` and ``configure_sampling`` with
    ``sampling`` (None: ``photoreal_sampling``, what the pipeline renders)."""
    configure_look(scene, render_cfg)
    configure_sampling(scene, render_cfg, photoreal_sampling(render_cfg) if sampling is None else sampling, seed)
