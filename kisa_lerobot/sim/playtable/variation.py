"""Seeded scene variation for generalisation tests, and its named levels (`kisa-playtable-demos
--variation=...`).

A level names what it changes and changes nothing else. Each factor (block colours, shapes and
sizes, furniture colours and textures, lighting, static-camera jitter, start placements) is drawn
from its own generator, seeded from the reset seed apart from the env's main generator, so under an
appearance level the same seed gives the same start placements, expert motions and physics as the
training look, only rendered differently; `shapes` changes the blocks' geometry and `placement` the
start poses, and nothing else. Levels combine with "+" (`shades+lighting`); `all` is every factor
at once (the L1 split of the generalisation study). `training` draws from pools disjoint from all
of them, for training demos that vary without showing L1's looks.

Every pool below avoids the training look on purpose (the training split is generated with
`none`): shades are other reds / blues / pinks than the training ones, `colors` paints each block
in a hue outside the training palette, sizes never equal the training 5 cm, placements lie in a
band outside the training ranges.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np

from kisa_lerobot.sim.playtable.scene import DEFAULT_BLOCK_RGB, PLACE_REGIONS, BlockGeometry
from kisa_lerobot.sim.playtable.state import BLOCKS

RGB = tuple[float, float, float]
VARIATION_STREAM = 0x5CE4E  # SeedSequence entropy beside the reset seed: the variation's own stream
TEXTURES = ("plain", "checker", "grain")  # furniture surface looks; "plain" is the training one
Box = tuple[tuple[float, float], tuple[float, float]]  # (x range, y range)


@dataclass(frozen=True)
class Appearance:
    """The per-reset, runtime-settable part of a variation (no recompile needed)."""

    block_rgb: dict[str, RGB]
    desk_rgb: RGB
    drawer_rgb: RGB
    cabinet_rgb: RGB
    texture: str
    light_dir: RGB
    light_diffuse: float
    ambient: float
    camera_dpos: RGB
    camera_dangle: RGB


DEFAULT_APPEARANCE = Appearance(
    block_rgb=DEFAULT_BLOCK_RGB,
    desk_rgb=(0.55, 0.4, 0.25),
    drawer_rgb=(0.35, 0.25, 0.15),
    cabinet_rgb=(0.45, 0.32, 0.2),
    texture="plain",
    light_dir=(0.15, 0.3, -1.0),
    light_diffuse=0.7,
    ambient=0.35,
    camera_dpos=(0.0, 0.0, 0.0),
    camera_dangle=(0.0, 0.0, 0.0),
)


@dataclass(frozen=True)
class SceneVariation:
    """Which factors vary and what they are drawn from; a factor left at None (or 0) keeps the
    training look. Shapes and sizes change the model, so the env recompiles it when they change
    (a compiled model is cached per geometry); everything else is set at reset."""

    block_colors: dict[str, tuple[RGB, ...]] | None = None  # per block name: the colours it may take
    block_shapes: tuple[str, ...] | None = None  # "box" and / or "cylinder"
    block_sizes: tuple[float, ...] | None = None  # edge length / diameter (m)
    desk_colors: tuple[RGB, ...] | None = None
    drawer_colors: tuple[RGB, ...] | None = None
    cabinet_colors: tuple[RGB, ...] | None = None
    textures: tuple[str, ...] | None = None  # of TEXTURES, on the desk, drawer and cabinet
    light_dir_jitter: float = 0.0  # max tilt of the main light from the training direction (radians)
    light_intensity: tuple[float, float] | None = None  # diffuse range of the main light
    ambient: tuple[float, float] | None = None  # headlight ambient range
    camera_pos_jitter: float = 0.0  # static camera, metres per axis
    camera_angle_jitter: float = 0.0  # static camera, radians per axis
    # start places of the blocks: {place: (outer box, inner box)}, sampled in the outer box outside
    # the inner one; the hand's start offset from home in (inner, outer] metres per axis, its yaw
    # offset in (inner, outer] radians
    place_bands: dict[str, tuple[Box, Box]] | None = None
    hand_offset_band: tuple[float, float] | None = None
    hand_yaw_band: tuple[float, float] | None = None

    @property
    def enabled(self) -> bool:
        return any(getattr(self, f.name) not in (None, 0.0) for f in fields(self))

    @property
    def needs_textures(self) -> bool:
        return self.textures is not None and any(t != "plain" for t in self.textures)

    def describe(self) -> dict:
        """The factors that vary, JSON-ready (what a dataset's meta records)."""
        return {f.name: _jsonable(getattr(self, f.name)) for f in fields(self) if getattr(self, f.name)}


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return [_jsonable(v) for v in x]
    return x


# The training ranges (scene.PLACE_REGIONS) grown by a band: the table by 3 cm in x (a block pushed
# 16 cm from the band's edge still stops short of the button and the switch, and one pushed into the
# drawer clears its side walls), 4 cm towards the robot and 1.5 cm towards the cabinet (a hand behind
# a block, pushing it into the drawer, stays clear of the door); the shelf halves only in depth (their
# x range already reaches the cabinet walls less a pad's width).
_TABLE = PLACE_REGIONS["table"][:2]
_SLIDER_L, _SLIDER_R = PLACE_REGIONS["slider_left"][:2], PLACE_REGIONS["slider_right"][:2]

LEVELS: dict[str, SceneVariation] = {
    "none": SceneVariation(),
    "shades": SceneVariation(
        block_colors={
            "red": ((0.6, 0.02, 0.05), (0.92, 0.18, 0.0), (0.72, 0.1, 0.22)),
            "blue": ((0.05, 0.1, 0.55), (0.25, 0.45, 0.95), (0.15, 0.3, 0.72)),
            "pink": ((0.95, 0.62, 0.82), (0.85, 0.3, 0.6), (1.0, 0.52, 0.62)),
        }
    ),
    "colors": SceneVariation(
        block_colors={
            "red": ((1.0, 0.5, 0.0), (0.95, 0.85, 0.1)),  # orange, yellow
            "blue": ((0.1, 0.62, 0.15), (0.0, 0.6, 0.55)),  # green, teal
            "pink": ((0.55, 0.25, 0.8), (0.92, 0.92, 0.9)),  # purple, white
        }
    ),
    "shapes": SceneVariation(block_shapes=("box", "cylinder"), block_sizes=(0.044, 0.047, 0.053, 0.056)),
    "furniture": SceneVariation(
        desk_colors=((0.7, 0.6, 0.45), (0.4, 0.4, 0.42), (0.8, 0.8, 0.78), (0.3, 0.35, 0.45)),
        drawer_colors=((0.6, 0.6, 0.6), (0.3, 0.4, 0.3), (0.55, 0.2, 0.15)),
        cabinet_colors=((0.25, 0.25, 0.28), (0.65, 0.55, 0.4), (0.35, 0.45, 0.55)),
        textures=TEXTURES,
    ),
    "lighting": SceneVariation(light_dir_jitter=0.5, light_intensity=(0.35, 1.0), ambient=(0.15, 0.5)),
    "camera": SceneVariation(camera_pos_jitter=0.03, camera_angle_jitter=0.05),
    "placement": SceneVariation(
        place_bands={
            "table": (((-0.21, 0.21), (-0.16, 0.075)), _TABLE),
            "slider_left": (((_SLIDER_L[0]), (0.205, 0.30)), _SLIDER_L),
            "slider_right": (((_SLIDER_R[0]), (0.205, 0.30)), _SLIDER_R),
        },
        hand_offset_band=(0.03, 0.06),
        hand_yaw_band=(0.2, 0.4),
    ),
}
LEVELS["all"] = None  # filled below: every factor at once


def combine(a: SceneVariation, b: SceneVariation) -> SceneVariation:
    """Both variations' factors; where both set one, their pools are joined (colours per block,
    shapes, sizes, ...) or the wider range is kept."""
    out = {}
    for f in fields(SceneVariation):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if not x or not y:
            out[f.name] = x or y
        elif isinstance(x, float):
            out[f.name] = max(x, y)
        elif f.name == "block_colors":
            out[f.name] = {c: tuple(dict.fromkeys(x.get(c, ()) + y.get(c, ()))) for c in BLOCKS}
        elif f.name in ("light_intensity", "ambient", "hand_offset_band", "hand_yaw_band"):
            out[f.name] = (min(x[0], y[0]), max(x[1], y[1]))
        elif isinstance(x, dict):
            out[f.name] = {**x, **y}
        else:
            out[f.name] = tuple(dict.fromkeys(x + y))
    return SceneVariation(**out)


_all = SceneVariation()
for _name, _var in LEVELS.items():
    if _var is not None:
        _all = combine(_all, _var)
LEVELS["all"] = _all

# Looks for the *training* demos (issue 32): every value lies outside both the training look and
# every pool above, so a model trained with it still meets L1 (`all`) unseen. Block shades stay
# recognisably red / blue / pink (the skill names depend on them), the furniture stays plain
# (the checker and grain textures are L1's), the light only brighter than L1's range, the blocks
# boxes of sizes L1 never draws; camera and placement stay the training ones (their L1 pools are
# ranges around them).
LEVELS["training"] = SceneVariation(
    block_colors={
        "red": ((0.78, 0.0, 0.12), (0.95, 0.28, 0.22), (0.66, 0.12, 0.08)),
        "blue": ((0.12, 0.25, 0.75), (0.2, 0.38, 0.62), (0.05, 0.15, 0.98)),
        "pink": ((0.92, 0.4, 0.85), (1.0, 0.68, 0.78), (0.88, 0.5, 0.68)),
    },
    block_sizes=(0.046, 0.054),
    desk_colors=((0.5, 0.45, 0.36), (0.62, 0.5, 0.48), (0.45, 0.5, 0.4)),
    drawer_colors=((0.45, 0.36, 0.3), (0.26, 0.3, 0.36)),
    cabinet_colors=((0.52, 0.42, 0.36), (0.32, 0.3, 0.22)),
    light_intensity=(1.02, 1.12),
    ambient=(0.51, 0.56),
)


def variation_level(name: str) -> SceneVariation:
    """The variation of a level name, or of several joined by "+" (e.g. "shades+lighting")."""
    parts = [p.strip() for p in str(name).split("+") if p.strip()]
    unknown = [p for p in parts if p not in LEVELS]
    if unknown or not parts:
        raise ValueError(
            f"Unknown variation level {name!r}; use one of {sorted(LEVELS)} or several joined by '+' "
            "(e.g. 'shades+lighting')."
        )
    out = SceneVariation()
    for p in parts:
        out = combine(out, LEVELS[p])
    return out


@dataclass(frozen=True)
class SceneDraw:
    """What one reset drew: the blocks' geometry, the appearance, and the placement bands in force."""

    block_geoms: dict[str, BlockGeometry]
    appearance: Appearance = DEFAULT_APPEARANCE
    place_bands: dict[str, tuple[Box, Box]] | None = None
    hand_offset_band: tuple[float, float] | None = None
    hand_yaw_band: tuple[float, float] | None = None
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready: per block shape / size / colour and the appearance (a demo's meta)."""
        app = asdict(self.appearance)
        return {
            "blocks": {
                c: {"shape": g.shape, "size": g.size, "rgb": list(self.appearance.block_rgb[c])}
                for c, g in self.block_geoms.items()
            },
            **{k: _jsonable(v) for k, v in app.items() if k != "block_rgb"},
            "placement_outside_training": self.place_bands is not None,
        }


_FACTORS = ("colors", "shapes", "furniture", "lighting", "camera")


def sample_variation(var: SceneVariation, seed: np.random.SeedSequence) -> SceneDraw:
    """Draw one scene from `var`; each factor from its own child stream of `seed`, so one level's
    draws do not depend on which other factors vary."""
    rngs = {
        name: np.random.default_rng(np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, i)))
        for i, name in enumerate(_FACTORS)
    }

    def pick(rng, pool):
        return pool[int(rng.integers(len(pool)))]

    d = DEFAULT_APPEARANCE
    geoms = {}
    for c in BLOCKS:
        shape = str(pick(rngs["shapes"], var.block_shapes)) if var.block_shapes else "box"
        size = float(pick(rngs["shapes"], var.block_sizes)) if var.block_sizes else BlockGeometry().size
        if shape not in ("box", "cylinder"):
            raise ValueError(f"SceneVariation.block_shapes has {shape!r}; use 'box' or 'cylinder'.")
        geoms[c] = BlockGeometry(shape=shape, size=size)
    block_rgb = dict(d.block_rgb)
    if var.block_colors:
        block_rgb = {c: tuple(pick(rngs["colors"], var.block_colors[c])) for c in BLOCKS}
    r = rngs["furniture"]
    desk = tuple(pick(r, var.desk_colors)) if var.desk_colors else d.desk_rgb
    drawer = tuple(pick(r, var.drawer_colors)) if var.drawer_colors else d.drawer_rgb
    cabinet = tuple(pick(r, var.cabinet_colors)) if var.cabinet_colors else d.cabinet_rgb
    texture = str(pick(r, var.textures)) if var.textures else d.texture
    if texture not in TEXTURES:
        raise ValueError(f"SceneVariation.textures has {texture!r}; use any of {TEXTURES}.")
    r = rngs["lighting"]
    light_dir = d.light_dir
    if var.light_dir_jitter:
        light_dir = _tilt(
            np.asarray(d.light_dir), r.uniform(0, var.light_dir_jitter), r.uniform(0, 2 * np.pi)
        )
    diffuse = float(r.uniform(*var.light_intensity)) if var.light_intensity else d.light_diffuse
    ambient = float(r.uniform(*var.ambient)) if var.ambient else d.ambient
    r = rngs["camera"]
    dpos = tuple(float(v) for v in r.uniform(-1, 1, 3) * var.camera_pos_jitter)
    dangle = tuple(float(v) for v in r.uniform(-1, 1, 3) * var.camera_angle_jitter)
    app = Appearance(block_rgb, desk, drawer, cabinet, texture, light_dir, diffuse, ambient, dpos, dangle)
    return SceneDraw(geoms, app, var.place_bands, var.hand_offset_band, var.hand_yaw_band)


def _tilt(v: np.ndarray, angle: float, azimuth: float) -> RGB:
    """`v` turned by `angle` towards the direction `azimuth` around it (Rodrigues)."""
    v = v / np.linalg.norm(v)
    a = np.cross(v, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(v, a)
    axis = np.cos(azimuth) * a + np.sin(azimuth) * b
    out = v * np.cos(angle) + np.cross(axis, v) * np.sin(angle)
    return tuple(float(x) for x in out)


def sample_in_band(rng: np.random.Generator, outer: Box, inner: Box) -> np.ndarray:
    """A uniform point of `outer` outside `inner` (rejection sampling)."""
    (x0, x1), (y0, y1) = outer
    (ix0, ix1), (iy0, iy1) = inner
    for _ in range(1000):
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if not (ix0 <= x <= ix1 and iy0 <= y <= iy1):
            return np.array([x, y])
    raise ValueError(f"The band {outer} minus {inner} is (nearly) empty; widen the outer box.")


def offset_in_band(rng: np.random.Generator, band: tuple[float, float], n: int) -> np.ndarray:
    """`n` offsets, each in [-outer, outer], with the largest magnitude in (inner, outer]."""
    inner, outer = band
    v = rng.uniform(-outer, outer, n)
    k = int(rng.integers(n))
    v[k] = np.sign(v[k] or 1.0) * rng.uniform(inner, outer)
    return v


__all__ = [
    "Appearance",
    "DEFAULT_APPEARANCE",
    "LEVELS",
    "SceneDraw",
    "SceneVariation",
    "TEXTURES",
    "combine",
    "sample_variation",
    "variation_level",
]
