"""Random corpus scenes and their captions (image-level and region-level).

A scene is 2..``max_objects`` objects from the whole object library (every colour, texture,
size and shape, plus pretraining-only shapes) at random non-overlapping poses, seen from a random
camera under random lighting. Spatial words come from the render itself: left/right from the
objects' pixel centroids, front/behind from their distance to the camera.

Compositional hold-out: a fixed, seeded ~20% of colour x shape pairs (e.g. "red mug") never
appear in a training scene (so never in a training caption); held-out evaluation scenes always
contain one, as the caption's first object.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from mrest.envs import objects as lib
from mrest.pretrain import vocab

# Shapes the suites never use: pretraining is meant to be broader than any demonstration set.
EXTRA_CATEGORIES: dict[str, dict[str, float]] = {
    "ball": {"radius": 0.025},
    "can": {"radius": 0.021, "half_h": 0.038},
    "plate": {"radius": 0.048, "half_h": 0.006},
}
CATEGORIES: tuple[str, ...] = tuple(lib.CATEGORIES) + tuple(EXTRA_CATEGORIES)
COLOURS: tuple[str, ...] = tuple(lib.PALETTE)
SIZES: tuple[str, ...] = tuple(lib.SIZES)
TEXTURES: tuple[str, ...] = tuple(lib.TEXTURES)
TABLE_CENTER = np.array([lib.TABLE_CENTER[0], lib.TABLE_CENTER[1], lib.TABLE_TOP_Z])


@dataclass(frozen=True)
class SceneObject:
    """One object of a corpus scene."""

    category: str
    """A name from :data:`CATEGORIES`."""
    colour: str
    """A key of the library palette."""
    size: str
    """A key of the library sizes."""
    texture: str
    """A library texture name."""
    x: float
    """World x of the footprint centre (metres)."""
    y: float
    """World y of the footprint centre (metres)."""
    yaw: float
    """Rotation about z (radians)."""


@dataclass(frozen=True)
class SceneView:
    """Camera and lighting of one render."""

    lookat: tuple[float, float, float]
    """Point the free camera looks at."""
    distance: float
    """Camera distance from ``lookat`` (metres)."""
    azimuth: float
    """Degrees; 180 looks from +x towards the robot, like the suites' third-person camera."""
    elevation: float
    """Degrees, negative looks down."""
    ambient: float
    """Headlight ambient intensity."""
    diffuse: float
    """Scale of the scene lights' diffuse intensity."""
    table_rgb: tuple[float, float, float]
    """Colour of the table top."""
    floor_rgb: tuple[float, float, float]
    """Colour of the floor."""


def footprint_radius(category: str, size: str) -> float:
    """Radius of the object's footprint circle (for non-overlapping placement)."""
    s = lib.SIZES[size]
    if category in EXTRA_CATEGORIES:
        return EXTRA_CATEGORIES[category]["radius"] * s
    return lib.ObjectSpec(category, "white", size).footprint.radius



HELDOUT_PAIR_FRACTION = 0.2
TEXTURE_PROBS = {"plain": 0.5, "checker": 0.25, "stripes": 0.25}
_LR_MARGIN_PX = 0.09   # |dx| / image width above which left/right is stated
_DEPTH_MARGIN_M = 0.05  # camera-distance difference above which front/behind is stated


def is_heldout_pair(colour: str, category: str) -> bool:
    """Deterministic ~20% of (colour, category) pairs, held out of every training caption."""
    digest = hashlib.sha256(f"mrest-mini-heldout:{colour}:{category}".encode()).digest()
    return digest[0] < int(256 * HELDOUT_PAIR_FRACTION)


def heldout_pairs() -> list[tuple[str, str]]:
    return [(c, k) for k in CATEGORIES for c in COLOURS if is_heldout_pair(c, k)]


@dataclass(frozen=True)
class SceneRanges:
    """Ranges of the random scene parameters."""

    min_objects: int = 2
    """Fewest objects in a scene."""
    max_objects: int = 4
    """Most objects in a scene."""
    spread: float = 0.16
    """Objects lie within this radius (m) of the table centre."""
    distance: tuple[float, float] = (0.4, 0.95)
    """Camera distance range (m); the suites' third-person camera is at about 0.95."""
    azimuth: tuple[float, float] = (110.0, 250.0)
    """Camera azimuth range (deg); 180 is the suites' viewing direction."""
    elevation: tuple[float, float] = (-75.0, -25.0)
    """Camera elevation range (deg)."""
    min_pixels: int = 6
    """Every object must cover at least this many pixels, else the scene is re-drawn."""


def _sample_attributes(rng: np.random.Generator, n: int, heldout_first: bool
                       ) -> list[tuple[str, str, str, str]]:
    textures = list(TEXTURE_PROBS)
    probs = np.array(list(TEXTURE_PROBS.values()))
    out: list[tuple[str, str, str, str]] = []
    pairs: set[tuple[str, str]] = set()
    while len(out) < n:
        cat = str(rng.choice(CATEGORIES))
        col = str(rng.choice(COLOURS))
        held = is_heldout_pair(col, cat)
        want_held = heldout_first and not out
        if held != want_held or (col, cat) in pairs:
            continue
        pairs.add((col, cat))  # unique colour+shape keeps every region caption unambiguous
        out.append((cat, col, str(rng.choice(SIZES)), str(rng.choice(textures, p=probs))))
    return out


def _sample_poses(rng: np.random.Generator, radii: list[float], spread: float,
                  center: np.ndarray) -> list[tuple[float, float]] | None:
    placed: list[tuple[float, float]] = []
    for r in radii:
        for _ in range(50):
            rho, phi = spread * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
            p = (center[0] + rho * np.cos(phi), center[1] + rho * np.sin(phi))
            if all(np.hypot(p[0] - q[0], p[1] - q[1]) > r + rq + 0.01
                   for q, rq in zip(placed, radii, strict=False)):
                placed.append(p)
                break
        else:
            return None
    return placed


def sample_scene(rng: np.random.Generator, ranges: SceneRanges, heldout: bool
                 ) -> tuple[list[SceneObject], SceneView]:
    """One random scene; ``heldout`` makes its first object a held-out colour x shape pair."""
    while True:
        n = int(rng.integers(ranges.min_objects, ranges.max_objects + 1))
        attrs = _sample_attributes(rng, n, heldout)
        radii = [footprint_radius(cat, size) for cat, _, size, _ in attrs]
        poses = _sample_poses(rng, radii, ranges.spread, TABLE_CENTER)
        if poses is not None:
            break
    objs = [SceneObject(cat, col, size, tex, float(x), float(y), float(rng.uniform(-np.pi, np.pi)))
            for (cat, col, size, tex), (x, y) in zip(attrs, poses, strict=True)]
    look = TABLE_CENTER + np.array([*rng.normal(0, 0.03, 2), 0.02])
    wood = np.array([0.62, 0.50, 0.36]) * rng.uniform(0.6, 1.25)
    table = wood if rng.uniform() < 0.6 else rng.uniform(0.15, 0.85, 3)
    view = SceneView(
        lookat=tuple(float(v) for v in look),
        distance=float(rng.uniform(*ranges.distance)),
        azimuth=float(rng.uniform(*ranges.azimuth)),
        elevation=float(rng.uniform(*ranges.elevation)),
        ambient=float(rng.uniform(0.3, 0.6)),
        diffuse=float(rng.uniform(0.5, 1.4)),
        table_rgb=tuple(float(v) for v in np.clip(table, 0, 1)),
        floor_rgb=tuple(float(v) for v in rng.uniform(0.1, 0.6, 3)),
    )
    return objs, view


def camera_position(view: SceneView) -> np.ndarray:
    """World position of the free camera (MuJoCo's azimuth/elevation convention)."""
    az, el = np.deg2rad(view.azimuth), np.deg2rad(view.elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return np.asarray(view.lookat) - view.distance * forward


@dataclass(frozen=True)
class SceneLayout:
    """What the render says about each object: pixel centroid and camera distance."""

    centroid_x: np.ndarray
    """(K,) mean pixel column / width, in [0, 1]."""
    depth: np.ndarray
    """(K,) distance from the camera to the object's footprint centre (m)."""


def layout_from_render(objs: list[SceneObject], view: SceneView, seg: np.ndarray) -> SceneLayout:
    cam = camera_position(view)
    cols = np.arange(seg.shape[1])
    cx = np.array([(cols[None, :] * (seg == i)).sum() / max((seg == i).sum(), 1)
                   for i in range(len(objs))]) / seg.shape[1]
    depth = np.array([np.linalg.norm(np.array([o.x, o.y, 0.0]) - cam) for o in objs])
    return SceneLayout(cx, depth)


def relation(layout: SceneLayout, a: int, b: int) -> str:
    """Spatial relation of object ``a`` to object ``b`` as seen in the image."""
    dx = layout.centroid_x[a] - layout.centroid_x[b]
    if abs(dx) >= _LR_MARGIN_PX:
        return "left" if dx < 0 else "right"
    dd = layout.depth[a] - layout.depth[b]
    if abs(dd) >= _DEPTH_MARGIN_M:
        return "front" if dd < 0 else "behind"
    return "near"


def phrase(o: SceneObject, paraphrase: bool = False) -> str:
    return vocab.object_phrase(o.colour, o.category, o.size, o.texture, paraphrase)


def scene_caption(objs: list[SceneObject], layout: SceneLayout, rng: np.random.Generator,
                  paraphrase: bool = False, colour_swap: bool = False,
                  relation_flip: bool = False, heldout_phrasing: bool = False) -> str:
    """Caption naming every object, the first two with their spatial relation.

    ``paraphrase``: held-out synonyms *and* held-out phrasing; ``heldout_phrasing``: only the
    held-out templates and relation words (training words for the objects).
    ``colour_swap`` swaps the colours of the first two objects and ``relation_flip`` says the
    opposite relation: both make the hard negatives of the binding tests.
    """
    phrasing = paraphrase or heldout_phrasing
    a, b = objs[0], objs[1]
    if colour_swap:
        a, b = (SceneObject(a.category, b.colour, a.size, a.texture, a.x, a.y, a.yaw),
                SceneObject(b.category, a.colour, b.size, b.texture, b.x, b.y, b.yaw))
    rel = relation(layout, 0, 1)
    if relation_flip:
        rel = {"left": "right", "right": "left", "front": "behind", "behind": "front"}.get(rel, rel)
    rel_words = str(rng.choice(vocab.RELATION_WORDS[rel][1 if phrasing else 0]))
    templates = vocab.HELDOUT_TEMPLATES if phrasing else vocab.TRAIN_TEMPLATES
    rest_t = vocab.HELDOUT_REST if phrasing else vocab.TRAIN_REST
    rest = "".join(rest_t.format(c=vocab.with_article(phrase(o, paraphrase))) for o in objs[2:])
    return str(rng.choice(templates)).format(a=vocab.with_article(phrase(a, paraphrase)),
                                             rel=rel_words,
                                             b=vocab.with_article(phrase(b, paraphrase)),
                                             rest=rest)


def region_caption(o: SceneObject, paraphrase: bool = False) -> str:
    t = vocab.REGION_TEMPLATE_HELDOUT if paraphrase else vocab.REGION_TEMPLATE_TRAIN
    return t.format(obj=phrase(o, paraphrase))
