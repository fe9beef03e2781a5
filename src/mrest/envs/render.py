"""Fast headless offscreen rendering of several cameras of one MuJoCo model.

One OpenGL context per process is shared by every model (creating one costs ~0.1 s, and suites
recompile their model every episode); each model gets its own ``MjrContext`` and ``MjvScene``.
Shadows, reflections, skybox and offscreen multisampling are off: on a 2-core CPU box that takes
a small frame from ~45 ms to well under 1 ms. Set ``MUJOCO_GL=egl`` (the default chosen here when
unset) for headless rendering.
"""

from __future__ import annotations

import contextlib
import os
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

_GL_CONTEXT: Any = None
_GL_SIZE = 0


def configure_fast_visuals(spec: mujoco.MjSpec, width: int, height: int | None = None,
                           low_poly: bool = False) -> None:
    """Turn off the expensive visual features of ``spec`` and size its offscreen buffer.

    ``low_poly`` also tessellates primitives coarsely (16 slices, 3 stacks, 1 quad per box face
    instead of 28 / 16 / 4): software GL spends most of a small frame transforming vertices,
    so this cuts a table-top frame ~4x, at no visible cost below ~128 px.
    """
    spec.visual.quality.offsamples = 0
    spec.visual.quality.shadowsize = 0
    if low_poly:
        spec.visual.quality.numslices = 16
        spec.visual.quality.numstacks = 3
        spec.visual.quality.numquads = 1
    spec.visual.global_.offwidth = max(int(width), 64)
    spec.visual.global_.offheight = max(int(height or width), 64)
    for light in spec.lights:
        light.castshadow = False


def _gl_context(size: int) -> Any:
    """The process's GL context (at least ``size`` px a side), made current on this thread."""
    global _GL_CONTEXT, _GL_SIZE
    if _GL_CONTEXT is None or size > _GL_SIZE:
        if _GL_CONTEXT is not None:
            _GL_CONTEXT.free()
        _GL_SIZE = max(size, 512)
        _GL_CONTEXT = mujoco.GLContext(_GL_SIZE, _GL_SIZE)
    _GL_CONTEXT.make_current()
    return _GL_CONTEXT


class MultiCameraRenderer:
    """Renders named cameras of one model at per-camera sizes into uint8 RGB arrays."""

    def __init__(self, model: mujoco.MjModel, max_geom: int = 2000):
        self.model = model
        size = max(model.vis.global_.offwidth, model.vis.global_.offheight)
        _gl_context(size)
        self._scene = mujoco.MjvScene(model=model, maxgeom=max_geom)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        self._option = mujoco.MjvOption()
        # Visual geoms are groups 0-2; collision-only (3), helpers (4) and switched-off (5) hidden.
        for group in (3, 4, 5):
            self._option.geomgroup[group] = 0
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)

    def render(self, data: mujoco.MjData, camera: str | int, height: int, width: int
               ) -> np.ndarray:
        """Render ``camera`` to a (height, width, 3) uint8 image (top row first)."""
        cam_id = camera
        return self.render_many(data, [(cam_id, height, width)])[0]

    def render_many(self, data: mujoco.MjData, views: list[tuple[str | int, int, int]],
                    skip_groups: dict[str | int, tuple[int, ...]] | None = None,
                    show_groups: dict[str | int, tuple[int, ...]] | None = None
                    ) -> list[np.ndarray]:
        """Render several (camera, height, width) views side by side, read back at once.

        Software OpenGL rasterises lazily, so each read-back is a full pipeline flush; one read
        for all cameras of an instant costs less than one per camera. ``skip_groups`` maps a
        camera to geom groups it cannot see anyway (fewer draw calls); ``show_groups`` to
        normally hidden groups (3-5) it draws, e.g. scenery that only that camera can see.
        """
        total_w, max_h = sum(v[2] for v in views), max(v[1] for v in views)
        if total_w > self.model.vis.global_.offwidth or max_h > self.model.vis.global_.offheight:
            raise ValueError(f"views need a {total_w}x{max_h} offscreen buffer; the model has "
                             f"{self.model.vis.global_.offwidth}x"
                             f"{self.model.vis.global_.offheight} (configure_fast_visuals)")
        _gl_context(max(total_w, max_h))  # makes it current (once: each call costs)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        x = 0
        rects = []
        for camera, height, width in views:
            cam_id = camera if isinstance(camera, int) else mujoco.mj_name2id(
                self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam_id < 0:
                raise KeyError(f"no camera named {camera!r}")
            self._camera.fixedcamid = cam_id
            skip = (skip_groups or {}).get(camera, ())
            show = (show_groups or {}).get(camera, ())
            groups = self._option.geomgroup
            for g in skip:
                groups[g] = 0
            for g in show:
                groups[g] = 1
            mujoco.mjv_updateScene(self.model, data, self._option, None, self._camera,
                                   mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
            for g in skip:
                groups[g] = 1
            for g in show:
                groups[g] = 0
            rect = mujoco.MjrRect(x, 0, width, height)
            mujoco.mjr_render(rect, self._scene, self._ctx)
            rects.append((x, height, width))
            x += width
        buf = np.empty((max_h, total_w, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(buf, None, mujoco.MjrRect(0, 0, total_w, max_h), self._ctx)
        # OpenGL reads bottom row first.
        return [np.ascontiguousarray(buf[:h, x0:x0 + w][::-1]) for x0, h, w in rects]

    def close(self) -> None:
        if self._ctx is not None:
            _gl_context(1)
            self._ctx.free()
            self._ctx = None

    def __del__(self) -> None:
        # At interpreter shutdown the GL context may already be gone.
        with contextlib.suppress(Exception):
            self.close()
