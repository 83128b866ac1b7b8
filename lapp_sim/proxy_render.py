"""A second renderer for the proxy-real domain: pybullet's EGL plugin (OpenGL), not TinyRenderer.

Why a second renderer: a proxy for real recordings must not come from the distribution the model
was trained on, and every training frame (sim and twin) is TinyRenderer's. The EGL plugin
rasterises the same ``World`` with OpenGL shaders (Mesa's llvmpipe here, headless, in a
``DIRECT`` client): its shading, specular highlights, sky colour and texture filtering are its
own. What it honours of ``LightingSpec`` is the light's *direction* only (measured: ambient,
diffuse, specular, colour and shadow change no pixel), so ``proxy_lighting`` draws directions
from a range that no training draw has (``sample_lighting``: 35-85 deg elevation).

Two facts about the plugin decide the code's shape:

- it sees only bodies created after it is loaded into the client, so ``EglWorld`` loads it
  before ``World`` builds the scene;
- once loaded, every ``getCameraImage`` of that client goes through it, whatever ``renderer``
  says, and other clients keep TinyRenderer.

Geometry: it is a standard OpenGL rasteriser, so ``lapp_sim.render.camera_matrices`` without the
TinyRenderer offset puts every pixel where ``CameraSpec`` says (its segmentation matches the
compensated TinyRenderer's on 99.97 % of a 320 x 240 rig frame), and its depth buffer inverts to
metric z-depth with ``depth_buffer_to_metres`` (24-bit buffer: a fraction of a millimetre at the
rig's 1-2 m). Cost (2 shared cores): about 20 ms per 320 x 240 frame, after two warm-up frames
of 0.1-0.2 s per world (shader compilation, geometry upload); loading the plugin takes ~0.2 s.
Rendering twice is not bit-identical (llvmpipe's threads: a few pixels differ by one level).
"""

from __future__ import annotations

import importlib.util
import math
import pkgutil
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from lapp_data.scene import DEFAULT_LIGHTING, CameraSpec, LightingSpec
from lapp_data.specs import SpecError
from lapp_sim.render import Rendering, render
from lapp_sim.world import World

EGL_PLUGIN_MODULE = "eglRenderer"
"""pybullet's EGL renderer plugin, shipped in the pybullet wheel as an extension module."""


class ProxyRenderError(RuntimeError):
    """The EGL renderer cannot run here (no plugin, no EGL driver)."""


@dataclass(frozen=True)
class ProxyRenderConfig:
    """The proxy renderer's light: the only lighting input its shaders read is the direction."""

    light_elevation_deg: tuple[float, float] = (12.0, 30.0)
    """Inclusive range of the light's elevation above the table; below every training draw
    (``sample_lighting``: 35-85 deg), so shading and highlights fall at angles training never saw."""

    def __post_init__(self) -> None:
        low, high = self.light_elevation_deg
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low <= high <= 90.0):
            raise SpecError(f"light_elevation_deg: need 0 < low <= high <= 90, got {list(self.light_elevation_deg)}")


def proxy_lighting(rng: np.random.Generator, config: ProxyRenderConfig) -> LightingSpec:
    """A light for one proxy frame: a uniform azimuth, an elevation in the config's range; the other
    fields are the defaults, recorded for what they are (the EGL shaders ignore them)."""
    azimuth = rng.uniform(-math.pi, math.pi)
    elevation = math.radians(rng.uniform(*config.light_elevation_deg))
    direction = (math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation))
    return LightingSpec(direction=tuple(float(v) for v in direction), colour=DEFAULT_LIGHTING.colour,
                        ambient=DEFAULT_LIGHTING.ambient, diffuse=DEFAULT_LIGHTING.diffuse,
                        specular=DEFAULT_LIGHTING.specular, shadow=DEFAULT_LIGHTING.shadow)


def load_llvm_users_first() -> None:
    """Import triton (when installed: torch's CUDA wheels bring it) before the EGL plugin loads.

    The plugin brings Mesa's llvmpipe and its LLVM into the process; triton's own LLVM imported
    after that crashes the process (a segmentation fault in ``import triton``, which
    ``import torch._dynamo``, torchvision and so lapp_model do: seen with torch 2.14.1, Mesa 22.3).
    Loaded in the other order, both work, so a process may render proxy frames and then train or
    evaluate a model.
    """
    if importlib.util.find_spec("triton") is not None:
        # optional: triton comes with torch's CUDA wheels; imported here only so its LLVM loads first
        import triton  # noqa: F401


def egl_plugin_path() -> str:
    """The plugin's shared library, from the installed pybullet."""
    loader = pkgutil.get_loader(EGL_PLUGIN_MODULE)
    if loader is None:
        raise ProxyRenderError(f"pybullet's {EGL_PLUGIN_MODULE} plugin is not installed with this pybullet")
    return loader.get_filename()


class EglWorld(World):
    """A ``World`` whose client renders with the EGL plugin (loaded before the scene is built,
    because the plugin sees only bodies created after it)."""

    def _build(self) -> None:
        load_llvm_users_first()
        plugin = pb.loadPlugin(egl_plugin_path(), "_eglRendererPlugin", physicsClientId=self.client)
        if plugin < 0:
            raise ProxyRenderError("pybullet could not load its EGL renderer plugin (no EGL driver: libEGL_mesa?)")
        self.egl_plugin = plugin
        super()._build()


def render_proxy(world: EglWorld, camera: CameraSpec | None = None, lighting: LightingSpec | None = None) -> Rendering:
    """Render ``world`` with OpenGL through the EGL plugin; camera and light default to the spec's.

    The same ``Rendering`` as ``lapp_sim.render.render``: colour, body-id segmentation and metric
    z-depth (``far`` where nothing was hit), aligned with each other and with ``CameraSpec``.
    """
    if not isinstance(world, EglWorld):
        raise TypeError(f"render_proxy: needs an EglWorld (the plugin must precede the bodies), got {type(world).__name__}")
    return render(world, camera, lighting, renderer=pb.ER_BULLET_HARDWARE_OPENGL)


__all__ = ["EGL_PLUGIN_MODULE", "EglWorld", "ProxyRenderConfig", "ProxyRenderError", "egl_plugin_path",
           "proxy_lighting", "render_proxy"]
