"""A fast corpus renderer: one compiled model holding a pool of objects, re-posed per scene.

Compiling a model per caption would dominate the corpus cost, so the model is built once with
``copies`` mocap bodies for every (category, size) of the object library (plus a few shapes that
exist only in pretraining, for breadth). A scene moves the objects it uses onto the table and
parks the rest out of view, sets their colour (``geom_rgba``) and texture (``geom_matid``, white
textured materials tinted by the colour), then the lights, table colour and a free camera.
Each scene renders twice: RGB, and segmentation (which object covers each pixel).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

from mrest.envs import objects as lib  # noqa: E402
from mrest.envs.render import _gl_context, configure_fast_visuals  # noqa: E402
from mrest.pretrain.scenes import (  # noqa: E402
    CATEGORIES,
    EXTRA_CATEGORIES,
    SIZES,
    TEXTURES,
    SceneObject,
    SceneView,
)

_PARK = np.array([40.0, 40.0, -5.0])  # far outside every camera's view
_HIDDEN_GROUP = 5

def _add_extra_geoms(body, category: str, scale: float, material: str) -> None:
    b = EXTRA_CATEGORIES[category]
    g = body.add_geom()
    g.material = material
    if category == "ball":
        g.type = mujoco.mjtGeom.mjGEOM_SPHERE
        g.size = np.array([b["radius"] * scale, 0.0, 0.0])
        g.pos = np.array([0.0, 0.0, b["radius"] * scale])
    else:
        g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        g.size = np.array([b["radius"] * scale, b["half_h"] * scale, 0.0])
        g.pos = np.array([0.0, 0.0, b["half_h"] * scale])


def _build_pool_model(copies: int, size: int) -> tuple[mujoco.MjModel, dict, dict]:
    spec = mujoco.MjSpec()
    lib.add_table(spec)
    materials = {t: lib.add_object_materials(spec, lib.ObjectSpec("block", "white", "medium", t))
                 for t in TEXTURES}
    slots: dict[tuple[str, str], list[str]] = {}
    for cat in CATEGORIES:
        for sz in SIZES:
            for k in range(copies):
                body = spec.worldbody.add_body()
                body.name = f"pool_{cat}_{sz}_{k}"
                body.mocap = True
                body.pos = _PARK.copy()
                if cat in EXTRA_CATEGORIES:
                    _add_extra_geoms(body, cat, lib.SIZES[sz], materials["plain"])
                else:
                    lib.add_object_geoms(body, spec, lib.ObjectSpec(cat, "white", sz, "plain"))
                slots.setdefault((cat, sz), []).append(body.name)
    for g in spec.geoms:  # rendering only: no contacts to compute
        g.contype = g.conaffinity = 0
    configure_fast_visuals(spec, size)
    spec.visual.global_.fovy = 45.0
    model = spec.compile()
    mat_ids = {t: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, m)
               for t, m in materials.items()}
    return model, slots, mat_ids


class CorpusRenderer:
    """Renders :class:`SceneObject` lists under a :class:`SceneView` to RGB + object masks."""

    def __init__(self, size: int = 64, copies: int = 3) -> None:
        self.size = size
        self.copies = copies
        self.model, slot_names, self._mat_ids = _build_pool_model(copies, size)
        m = self.model
        self.data = mujoco.MjData(m)
        self._slots = {key: [m.body(n).mocapid[0] for n in names]
                       for key, names in slot_names.items()}
        self._slot_geoms = {}
        for names in slot_names.values():
            for n in names:
                bid = m.body(n).id
                self._slot_geoms[m.body(n).mocapid[0]] = np.flatnonzero(m.geom_bodyid == bid)
        self._pool_geoms = np.concatenate(list(self._slot_geoms.values()))
        self._geom_mocap = np.full(m.ngeom, -1, dtype=np.int64)
        for mocap, geoms in self._slot_geoms.items():
            self._geom_mocap[geoms] = mocap
        self._table = m.geom("table_top").id
        self._floor = m.geom("floor").id
        self._light_diffuse = m.light_diffuse.copy()
        _gl_context(size)
        self._scene = mujoco.MjvScene(m, maxgeom=4 * m.ngeom + 100)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[_HIDDEN_GROUP] = 0
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._ctx = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_50.value)
        self._rect = mujoco.MjrRect(0, 0, size, size)
        self._buf = np.empty((size, size, 3), dtype=np.uint8)

    def _place(self, objs: Sequence[SceneObject]) -> list[int]:
        m, d = self.model, self.data
        d.mocap_pos[:] = _PARK
        # Unused pool geoms go to a hidden group: not even added to the scene (drawing parked
        # geoms costs as much as drawing visible ones in software GL).
        m.geom_group[self._pool_geoms] = _HIDDEN_GROUP
        used: dict[tuple[str, str], int] = {}
        mocaps = []
        for o in objs:
            key = (o.category, o.size)
            k = used.get(key, 0)
            if k >= self.copies:
                raise ValueError(f"more than {self.copies} {o.size} {o.category}s in one scene")
            used[key] = k + 1
            mocap = self._slots[key][k]
            d.mocap_pos[mocap] = (o.x, o.y, lib.TABLE_TOP_Z + 0.0005)
            d.mocap_quat[mocap] = (np.cos(o.yaw / 2), 0.0, 0.0, np.sin(o.yaw / 2))
            geoms = self._slot_geoms[mocap]
            rgba = np.array(lib.PALETTE[o.colour], dtype=np.float32)
            # (0.5, 0.5, 0.5, 1) means "use the material colour" to MuJoCo; nudge off it.
            if np.allclose(rgba, (0.5, 0.5, 0.5, 1.0)):
                rgba[:3] += 0.004
            m.geom_rgba[geoms] = rgba
            m.geom_matid[geoms] = self._mat_ids[o.texture]
            m.geom_group[geoms] = 0
            mocaps.append(mocap)
        mujoco.mj_kinematics(m, d)
        return mocaps

    def _set_view(self, view: SceneView) -> None:
        m, cam = self.model, self._camera
        cam.lookat[:] = view.lookat
        cam.distance = view.distance
        cam.azimuth = view.azimuth
        cam.elevation = view.elevation
        m.vis.headlight.ambient[:] = view.ambient
        m.vis.headlight.diffuse[:] = 0.35
        m.light_diffuse[:] = self._light_diffuse * view.diffuse
        m.geom_rgba[self._table] = (*view.table_rgb, 1.0)
        m.geom_rgba[self._floor] = (*view.floor_rgb, 1.0)

    def _draw(self, segment: bool) -> np.ndarray:
        _gl_context(self.size)  # makes it current
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = int(segment)
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = int(segment)
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._buf, None, self._rect, self._ctx)
        return self._buf[::-1].copy()  # OpenGL reads the bottom row first

    def render(self, objs: Sequence[SceneObject], view: SceneView
               ) -> tuple[np.ndarray, np.ndarray]:
        """-> RGB (S, S, 3) uint8 and object index map (S, S) int8 (-1 = no object)."""
        mocaps = self._place(objs)
        self._set_view(view)
        mujoco.mjv_updateScene(self.model, self.data, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        rgb = self._draw(segment=False)
        seg = self._draw(segment=True).astype(np.int64)
        segid = seg[..., 0] + (seg[..., 1] << 8) + (seg[..., 2] << 16)  # 0 = background
        lut = np.full(self._scene.ngeom + 1, -1, dtype=np.int8)
        mocap_to_obj = {mc: i for i, mc in enumerate(mocaps)}
        for i in range(self._scene.ngeom):
            g = self._scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.segid >= 0:
                obj = mocap_to_obj.get(int(self._geom_mocap[g.objid]), -1)
                lut[g.segid + 1] = obj
        return rgb, lut[np.clip(segid, 0, len(lut) - 1)]

    def close(self) -> None:
        if self._ctx is not None:
            _gl_context(self.size)
            self._ctx.free()
            self._ctx = None
