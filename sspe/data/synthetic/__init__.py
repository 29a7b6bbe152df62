"""Synthetic LINEMOD-like benchmark, generated offline in BOP format (the companion's default data).

Procedural stand-ins for the eight Occlusion-LINEMOD objects (:mod:`.objects`), a headless renderer
(:mod:`.render`: moderngl/EGL or numpy), backgrounds from bundled images (:mod:`.backgrounds`), the
four kinds of image (:mod:`.scenes`), BOP output (:mod:`.writer`) and the driver (:mod:`.generate`),
sized by the presets of :mod:`.presets`. Command line: ``python data_scripts/make_synthetic.py``.
"""

from sspe.data.synthetic.generate import generate
from sspe.data.synthetic.objects import build_object
from sspe.scale.data import PRESETS, SynthPreset, synth_preset
from sspe.data.synthetic.render import Light, Renderer, RenderMesh

__all__ = ["generate", "build_object", "PRESETS", "SynthPreset", "synth_preset", "Light", "Renderer", "RenderMesh"]
