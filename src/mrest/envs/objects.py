"""The procedural object library of the table-top suites (also used to render VLM corpora).

Everything is built in code from MuJoCo primitives, so there are no asset files:

* **categories** -- ``block``, ``cup``, ``mug``, ``shoe`` (train geometry) and ``bottle``
  (held-out geometry only);
* **sizes** -- ``small`` / ``medium`` (train) and ``large`` (held-out geometry), a uniform scale;
* **colours** -- :data:`PALETTE` (name -> RGBA), split into :data:`TRAIN_COLORS` and
  :data:`HELDOUT_COLORS`;
* **textures** -- ``plain`` / ``checker`` (train) and ``stripes`` (held-out visual).

Splits (:func:`split_pool`): ``train`` uses train colours, textures, categories and sizes;
``heldout-visual`` targets have an unseen colour or texture on a train shape; ``heldout-geometry``
targets have an unseen shape or size in a train colour and texture.

Frames: an object's body origin is the centre of its footprint at the bottom, so a pose
``(x, y, yaw)`` puts it upright on a table top at ``z = table_z``. The gripper of the suites
closes along the world y axis; objects whose grasp axis matters (mug, shoe) are built so that
their narrow side is along the body y axis, and are spawned with small yaw noise only.

Public API: :class:`ObjectSpec`, :func:`split_pool`, :func:`sample_object`,
:func:`add_object_geoms`, :func:`add_object_materials`, :func:`render_scene`.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

SplitName = Literal["train", "heldout-visual", "heldout-geometry"]
SPLITS: tuple[str, ...] = ("train", "heldout-visual", "heldout-geometry")

PALETTE: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.10, 0.10, 1.0),
    "green": (0.10, 0.65, 0.15, 1.0),
    "blue": (0.10, 0.25, 0.85, 1.0),
    "yellow": (0.95, 0.85, 0.10, 1.0),
    "orange": (0.95, 0.50, 0.05, 1.0),
    "purple": (0.50, 0.15, 0.70, 1.0),
    "pink": (0.98, 0.55, 0.75, 1.0),
    "white": (0.92, 0.92, 0.92, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "brown": (0.45, 0.27, 0.10, 1.0),
    "gray": (0.50, 0.50, 0.50, 1.0),
    "cyan": (0.10, 0.80, 0.85, 1.0),
    "lime": (0.60, 0.90, 0.10, 1.0),
    "navy": (0.05, 0.08, 0.40, 1.0),
    # held-out colours: never seen in training episodes.
    "teal": (0.00, 0.50, 0.50, 1.0),
    "maroon": (0.50, 0.05, 0.15, 1.0),
    "olive": (0.50, 0.50, 0.05, 1.0),
    "magenta": (0.90, 0.10, 0.75, 1.0),
    "gold": (0.85, 0.65, 0.15, 1.0),
    "beige": (0.85, 0.78, 0.60, 1.0),
}
HELDOUT_COLORS: tuple[str, ...] = ("teal", "maroon", "olive", "magenta", "gold", "beige")
TRAIN_COLORS: tuple[str, ...] = tuple(c for c in PALETTE if c not in HELDOUT_COLORS)

TEXTURES: tuple[str, ...] = ("plain", "checker", "stripes")
TRAIN_TEXTURES: tuple[str, ...] = ("plain", "checker")
HELDOUT_TEXTURES: tuple[str, ...] = ("stripes",)

SIZES: dict[str, float] = {"small": 0.85, "medium": 1.0, "large": 1.2}
TRAIN_SIZES: tuple[str, ...] = ("small", "medium")
HELDOUT_SIZES: tuple[str, ...] = ("large",)

CATEGORIES: tuple[str, ...] = ("block", "cup", "mug", "shoe", "bottle")
TRAIN_CATEGORIES: tuple[str, ...] = ("block", "cup", "mug", "shoe")
HELDOUT_CATEGORIES: tuple[str, ...] = ("bottle",)

PALM_CLEARANCE = 0.066
"""Grasp points lie at least this far below an object's top: the Panda's palm is ~8 cm above
the point between its finger pads."""

OBJECT_DENSITY = 400.0
"""kg/m^3 of every object geom: light, like the hollow plastic toys of table-top benchmarks."""


@dataclass(frozen=True)
class Footprint:
    """Geometry facts the scene sampler, the expert and success tests need (metres)."""

    half_x: float
    """Half extent along the body x axis."""
    half_y: float
    """Half extent along the body y axis (the gripper's closing axis)."""
    height: float
    """Total height above the body origin (bottom)."""
    grasp_z: float
    """Height of the grasp point above the bottom."""
    grasp_x: float = 0.0
    """Offset of the grasp point along body x (e.g. a shoe is grasped at its ankle)."""

    @property
    def radius(self) -> float:
        """Radius of the footprint's bounding circle, used for non-overlapping placement."""
        return float(np.hypot(self.half_x, self.half_y))


# Unscaled (size "medium") dimensions of every category, in metres.
_BASE: dict[str, dict[str, float]] = {
    "block": {"half": 0.022},
    "cup": {"radius": 0.026, "half_h": 0.045},
    "mug": {"radius": 0.025, "half_h": 0.035, "handle": 0.016},
    "shoe": {"half_len": 0.060, "half_w": 0.024, "sole": 0.008, "upper_h": 0.022},
    "bottle": {"radius": 0.022, "half_h": 0.050, "neck_r": 0.010, "neck_h": 0.022},
}


@dataclass(frozen=True)
class ObjectSpec:
    """One object instance: category, colour, size and texture (all names from this module)."""

    category: str
    """One of :data:`CATEGORIES`."""
    color: str
    """A key of :data:`PALETTE`."""
    size: str = "medium"
    """A key of :data:`SIZES`."""
    texture: str = "plain"
    """One of :data:`TEXTURES`."""

    def __post_init__(self) -> None:
        for value, allowed, what in ((self.category, CATEGORIES, "category"),
                                     (self.color, tuple(PALETTE), "colour"),
                                     (self.size, tuple(SIZES), "size"),
                                     (self.texture, TEXTURES, "texture")):
            if value not in allowed:
                raise ValueError(f"unknown object {what} {value!r}; choose from {allowed}")

    @property
    def scale(self) -> float:
        return SIZES[self.size]

    @property
    def name(self) -> str:
        """Unique identifier, e.g. ``"red_block_medium_plain"``."""
        return f"{self.color}_{self.category}_{self.size}_{self.texture}"

    @property
    def description(self) -> str:
        """What an instruction calls it, e.g. ``"red block"``."""
        return f"{self.color} {self.category}"

    @property
    def rgba(self) -> tuple[float, float, float, float]:
        return PALETTE[self.color]

    @property
    def footprint(self) -> Footprint:
        return _footprint(self.category, self.scale)

    def to_dict(self) -> dict[str, str]:
        return {"category": self.category, "color": self.color, "size": self.size,
                "texture": self.texture}

    @classmethod
    def from_dict(cls, d: dict[str, str]) -> ObjectSpec:
        return cls(d["category"], d["color"], d.get("size", "medium"), d.get("texture", "plain"))


def _footprint(category: str, s: float) -> Footprint:
    b = _BASE[category]
    if category == "block":
        h = b["half"] * s
        return Footprint(h, h, 2 * h, h)
    if category == "cup":
        r, hh = b["radius"] * s, b["half_h"] * s
        return Footprint(r, r, 2 * hh, 1.2 * hh)
    if category == "mug":
        r, hh = b["radius"] * s, b["half_h"] * s
        return Footprint(r + b["handle"] * s, r, 2 * hh, 1.1 * hh)
    if category == "shoe":
        hl, hw = b["half_len"] * s, b["half_w"] * s
        height = (b["sole"] + 2 * b["upper_h"]) * s
        # Grasp the upper (ankle) part, which sits over the back half of the sole.
        return Footprint(hl, hw, height, 0.6 * height, grasp_x=-0.35 * hl)
    if category == "bottle":
        r, hh = b["radius"] * s, b["half_h"] * s
        height = 2 * hh + 2 * b["neck_h"] * s
        # Grasp high on the body: the palm sits ~8 cm above the grasp point and must clear
        # the neck.
        return Footprint(r, r, height, max(1.1 * hh, min(height - PALM_CLEARANCE, 1.85 * hh)))
    raise ValueError(f"unknown category {category!r}")


# --------------------------------------------------------------------------- splits


@dataclass(frozen=True)
class Pool:
    """The attribute values a split may draw objects from."""

    categories: tuple[str, ...]
    colors: tuple[str, ...]
    sizes: tuple[str, ...]
    textures: tuple[str, ...]

    def all_specs(self) -> list[ObjectSpec]:
        return [ObjectSpec(c, col, sz, tx) for c, col, sz, tx in
                itertools.product(self.categories, self.colors, self.sizes, self.textures)]


TRAIN_POOL = Pool(TRAIN_CATEGORIES, TRAIN_COLORS, TRAIN_SIZES, TRAIN_TEXTURES)


def is_heldout_visual(obj: ObjectSpec) -> bool:
    """True if the object has a colour or texture never used in training."""
    return obj.color in HELDOUT_COLORS or obj.texture in HELDOUT_TEXTURES


def is_heldout_geometry(obj: ObjectSpec) -> bool:
    """True if the object has a shape or size never used in training."""
    return obj.category in HELDOUT_CATEGORIES or obj.size in HELDOUT_SIZES


def object_split(obj: ObjectSpec) -> str:
    """The split an object belongs to (``heldout-visual`` wins if it is held out both ways)."""
    if is_heldout_visual(obj):
        return "heldout-visual"
    if is_heldout_geometry(obj):
        return "heldout-geometry"
    return "train"


def split_pool(split: str) -> Pool:
    """Attribute values that objects of ``split`` may use (targets *and* distractors)."""
    if split == "train":
        return TRAIN_POOL
    if split == "heldout-visual":
        return Pool(TRAIN_CATEGORIES, tuple(PALETTE), TRAIN_SIZES, TEXTURES)
    if split == "heldout-geometry":
        return Pool(CATEGORIES, TRAIN_COLORS, tuple(SIZES), TRAIN_TEXTURES)
    raise ValueError(f"unknown split {split!r}; choose from {SPLITS}")


def split_objects(split: str) -> list[ObjectSpec]:
    """Every object a *target* of ``split`` can be (train objects are never held-out targets)."""
    pool = split_pool(split).all_specs()
    return [o for o in pool if object_split(o) == split]


def sample_object(rng: np.random.Generator, split: str) -> ObjectSpec:
    """A random target object of ``split``: held-out splits always draw a held-out object."""
    pool = split_pool(split)
    while True:
        obj = ObjectSpec(str(rng.choice(pool.categories)), str(rng.choice(pool.colors)),
                         str(rng.choice(pool.sizes)), str(rng.choice(pool.textures)))
        if object_split(obj) == split:
            return obj


def sample_distractors(rng: np.random.Generator, split: str, target: ObjectSpec, n: int
                       ) -> list[ObjectSpec]:
    """``n`` objects from ``split``'s pool that an instruction naming ``target`` cannot mean.

    A distractor never shares both colour and category with the target (so "the red block" stays
    unambiguous), and distractors differ from each other.
    """
    pool = split_pool(split)
    out: list[ObjectSpec] = []
    used = {(target.color, target.category)}
    while len(out) < n:
        obj = ObjectSpec(str(rng.choice(pool.categories)), str(rng.choice(pool.colors)),
                         str(rng.choice(pool.sizes)), str(rng.choice(pool.textures)))
        if (obj.color, obj.category) in used:
            continue
        used.add((obj.color, obj.category))
        out.append(obj)
    return out


# --------------------------------------------------------------------------- geometry


def material_name(obj: ObjectSpec) -> str:
    return f"mat_{obj.color}_{obj.texture}"


def add_object_materials(spec, obj: ObjectSpec) -> str:
    """Add (once) the material and texture of ``obj`` to ``spec``; return the material name."""
    name = material_name(obj)
    if any(m.name == name for m in spec.materials):
        return name
    import mujoco

    rgba = np.array(obj.rgba)
    mat = spec.add_material(name=name)
    mat.specular = 0.2
    mat.shininess = 0.2
    if obj.texture == "plain":
        mat.rgba = rgba
        return name
    tex = spec.add_texture(name=f"tex_{obj.color}_{obj.texture}")
    tex.type = mujoco.mjtTexture.mjTEXTURE_CUBE
    tex.width = tex.height = 32
    dark = np.clip(rgba[:3] * 0.45, 0, 1)
    light = np.clip(rgba[:3] * 1.0 + 0.05, 0, 1)
    if obj.texture == "checker":
        tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
        tex.rgb1, tex.rgb2 = light, dark
        mat.texrepeat = np.array([2.0, 2.0])
    else:  # stripes: horizontal bands, drawn into the texture buffer
        tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_NONE
        tex.nchannel = 3
        rows = (np.arange(32) // 4) % 2 == 0  # (32,) band pattern
        face = np.where(rows[:, None, None], light, dark) * np.ones((32, 32, 3))
        img = np.tile(face, (6, 1, 1))  # cube textures stack the 6 faces vertically
        tex.height = 32 * 6
        tex.data = (img * 255).astype(np.uint8).tobytes()
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    mat.rgba = np.array([1.0, 1.0, 1.0, 1.0])
    return name


def add_object_geoms(body, spec, obj: ObjectSpec, contact: dict | None = None,
                     prefix: str = "") -> None:
    """Add the procedural geometry of ``obj`` to MjSpec ``body`` (origin = bottom centre).

    ``contact`` optionally overrides contact attributes of every geom (e.g. ``friction``,
    ``condim``, ``solref``); the suites pass their soft-contact settings here. Geoms are named
    ``"{body}_{prefix}_{part}"`` (``prefix`` lets one body carry several variants).
    """
    import mujoco

    mat = add_object_materials(spec, obj)
    s = obj.scale
    b = _BASE[obj.category]
    G = mujoco.mjtGeom
    # conaffinity 3: collide with world/objects (contype 1) and with the robot (contype 2).
    contact = {"condim": 4, "friction": np.array([1.0, 0.02, 0.002]), "contype": 1,
               "conaffinity": 3} | (contact or {})

    def geom(gtype, size, pos, name_suffix: str, **kw):
        g = body.add_geom()
        g.name = f"{body.name}_{prefix}_{name_suffix}" if prefix else f"{body.name}_{name_suffix}"
        g.type = gtype
        g.size = np.asarray(list(size) + [0.0] * (3 - len(size)), dtype=float)
        g.pos = np.asarray(pos, dtype=float)
        g.material = mat
        g.density = OBJECT_DENSITY
        for k, v in (contact | kw).items():
            setattr(g, k, v)
        return g

    if obj.category == "block":
        h = b["half"] * s
        geom(G.mjGEOM_BOX, (h, h, h), (0, 0, h), "box")
    elif obj.category == "cup":
        r, hh = b["radius"] * s, b["half_h"] * s
        geom(G.mjGEOM_CYLINDER, (r * 0.85, hh), (0, 0, hh), "body")
        # A wider rim band near the top makes the tapered silhouette of a cup.
        geom(G.mjGEOM_CYLINDER, (r, hh * 0.45), (0, 0, hh * 1.55), "rim")
    elif obj.category == "mug":
        r, hh, hd = b["radius"] * s, b["half_h"] * s, b["handle"] * s
        geom(G.mjGEOM_CYLINDER, (r, hh), (0, 0, hh), "body")
        geom(G.mjGEOM_BOX, (hd * 0.5, 0.004 * s, hh * 0.6), (r + hd * 0.5, 0, hh), "handle")
    elif obj.category == "shoe":
        hl, hw, sole, uh = b["half_len"] * s, b["half_w"] * s, b["sole"] * s, b["upper_h"] * s
        geom(G.mjGEOM_BOX, (hl, hw, sole / 2), (0, 0, sole / 2), "sole")
        geom(G.mjGEOM_BOX, (hl * 0.45, hw * 0.92, uh), (-hl * 0.35, 0, sole + uh), "upper")
        geom(G.mjGEOM_CAPSULE, (hw * 0.8, hl * 0.35), (hl * 0.4, 0, sole + hw * 0.6), "toe",
             quat=np.array([0.7071068, 0.0, 0.7071068, 0.0]))
    elif obj.category == "bottle":
        r, hh = b["radius"] * s, b["half_h"] * s
        nr, nh = b["neck_r"] * s, b["neck_h"] * s
        geom(G.mjGEOM_CYLINDER, (r, hh), (0, 0, hh), "body")
        geom(G.mjGEOM_CYLINDER, (nr, nh), (0, 0, 2 * hh + nh), "neck")
    else:
        raise ValueError(f"unknown category {obj.category!r}")


# --------------------------------------------------------------------------- scenes


@dataclass(frozen=True)
class CameraSpec:
    """A fixed camera looking from ``pos`` at ``lookat`` (world frame, metres)."""

    pos: tuple[float, float, float] = (1.0, 0.0, 0.72)
    """Camera position."""
    lookat: tuple[float, float, float] = (0.46, 0.0, 0.0)
    """Point the optical axis passes through."""
    fovy: float = 46.0
    """Vertical field of view in degrees."""


THIRD_PERSON_CAMERA = CameraSpec()
"""The static third-person view of the table-top suites (robot base at the origin)."""

TABLE_TOP_Z = 0.0
TABLE_CENTER = (0.5, 0.0)
TABLE_HALF = (0.45, 0.6)


def camera_xyaxes(pos: Sequence[float], lookat: Sequence[float]) -> np.ndarray:
    """MuJoCo ``xyaxes`` (6,) of a camera at ``pos`` looking at ``lookat``, world z up."""
    fwd = np.asarray(lookat, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:  # looking straight down: image up is world +x
        right = np.cross(fwd, [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return np.concatenate([right, up])


def add_camera(parent_body, name: str, cam: CameraSpec) -> None:
    import mujoco

    c = parent_body.add_camera()
    c.name = name
    c.pos = np.asarray(cam.pos, float)
    c.fovy = cam.fovy
    xy = camera_xyaxes(cam.pos, cam.lookat)
    c.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    c.alt.xyaxes = xy


def add_table(spec, with_lights: bool = True) -> None:
    """A wooden-looking table whose top is at z = 0 in front of the robot base, plus lights."""
    import mujoco

    wb = spec.worldbody
    mat = spec.add_material(name="mat_table")
    mat.rgba = np.array([0.62, 0.50, 0.36, 1.0])
    floor_mat = spec.add_material(name="mat_floor")
    floor_mat.rgba = np.array([0.30, 0.32, 0.35, 1.0])
    top = wb.add_geom()
    top.name = "table_top"
    top.type = mujoco.mjtGeom.mjGEOM_BOX
    top.size = np.array([TABLE_HALF[0] + 0.25, TABLE_HALF[1], 0.02])
    top.pos = np.array([TABLE_CENTER[0] - 0.2, TABLE_CENTER[1], TABLE_TOP_Z - 0.02])
    top.material = "mat_table"
    top.friction = np.array([0.8, 0.01, 0.001])
    top.contype, top.conaffinity = 1, 3
    floor = wb.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = np.array([3.0, 3.0, 1.5])  # z = render grid spacing: few quads
    floor.pos = np.array([0.0, 0.0, -0.75])
    floor.material = "mat_floor"
    floor.contype = floor.conaffinity = 0
    if with_lights:
        for pos, diffuse in (((0.5, 0.0, 2.0), 0.6), ((1.5, -1.0, 1.5), 0.35),
                             ((1.5, 1.0, 1.5), 0.35)):
            light = wb.add_light()
            light.pos = np.array(pos)
            light.dir = np.array(TABLE_CENTER + (0.0,)) - np.array(pos)
            light.diffuse = np.array([diffuse] * 3)
            light.specular = np.array([0.1] * 3)
            light.castshadow = False
    spec.visual.headlight.ambient = np.array([0.35, 0.35, 0.35])
    spec.visual.headlight.diffuse = np.array([0.3, 0.3, 0.3])


def add_free_object(spec, obj: ObjectSpec, pose: Sequence[float], name: str,
                    free: bool = True, contact: dict | None = None):
    """Add ``obj`` as body ``name`` at ``pose = (x, y, yaw)`` on the table; return the body."""
    x, y, yaw = (float(v) for v in pose)
    body = spec.worldbody.add_body()
    body.name = name
    body.pos = np.array([x, y, TABLE_TOP_Z + 0.0005])
    body.quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    if free:
        body.add_freejoint().name = f"{name}_free"
    add_object_geoms(body, spec, obj, contact)
    return body


def render_scene(objects: Sequence[ObjectSpec], poses: Sequence[Sequence[float]],
                 camera: CameraSpec | None = None, size: int | tuple[int, int] = 224
                 ) -> np.ndarray:
    """Render ``objects`` at ``poses`` ((x, y, yaw) each) on the table, without the robot.

    For building image corpora (e.g. VLM pretraining) without stepping an environment. Returns a
    (H, W, 3) uint8 image; ``size`` is an int (square) or ``(height, width)``.
    """
    import mujoco

    from mrest.envs.render import MultiCameraRenderer, configure_fast_visuals

    if len(objects) != len(poses):
        raise ValueError(f"{len(objects)} objects but {len(poses)} poses")
    h, w = (size, size) if isinstance(size, int) else size
    spec = mujoco.MjSpec()
    add_table(spec)
    for i, (obj, pose) in enumerate(zip(objects, poses, strict=True)):
        add_free_object(spec, obj, pose, f"obj{i}", free=False)
    add_camera(spec.worldbody, "view", camera or THIRD_PERSON_CAMERA)
    configure_fast_visuals(spec, w, h)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer = MultiCameraRenderer(model)
    try:
        return renderer.render(data, "view", h, w)
    finally:
        renderer.close()
