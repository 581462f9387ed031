"""Which renderer a robot draws with: the compiled one (the default) or the numpy reference, the same bytes."""

from __future__ import annotations

from .render import CameraRig, Renderer
from .world import World

RENDERERS = ("compiled", "numpy")


def make_renderer(world: World, rig: CameraRig | None = None, kind: str = "compiled") -> Renderer:
    """The renderer a robot draws with: ``compiled`` (`render_compiled.CompiledRenderer`, the default) or ``numpy``
    (`render.Renderer`, the reference). Both give the same bytes; the compiled one falls back to numpy where numba cannot
    be imported."""
    if kind not in RENDERERS:
        raise ValueError(f"renderer must be one of {', '.join(RENDERERS)}, not {kind!r}")
    if kind == "compiled":
        try:
            from .render_compiled import CompiledRenderer
        except ImportError:  # no numba on this platform: the reference draws the same images
            return Renderer(world, rig)
        return CompiledRenderer(world, rig)
    return Renderer(world, rig)
