"""Playtable's MuJoCo scene: the MJCF text and its fixed geometry.

The env (env.py) and the experts (experts.py) both read the constants below, so the geometry lives
in one place. Layout (metres, world frame; x = the robot's right when it faces the desk, y away from
the robot, z up; the desk top is z = 0):

- desk top x in [-0.5, 0.5], y in [-0.2, 0.36];
- drawer under the desk top, opening towards -y (slide 0..0.2 m), knob on its front;
- cabinet at the back (y 0.17..0.36) with a shelf (the "slider" surface, z = 0.10) split into a left
  and a right half (x < 0 / x > 0) and a sliding door in front (slide 0..0.3 m along +x; at 0 it covers
  the left half, at 0.3 the right half), knob on the door;
- a spring button (left, x = -0.40) that toggles the green LED behind it, a switch knob (right,
  x = 0.37..0.43) sliding along x whose position turns the lightbulb (on the cabinet) on or off;
- three free blocks; a free hand welded to a mocap body, with two finger pads on slide joints
  (embodiments.py: the training hand and a second embodiment).

Seeded appearance, geometry and placement variation lives in variation.py.

Contact settings are the verified ones of ARCHITECTURE.md section 13 (implicitfast, elliptic cones,
impratio 10, condim 4 on pads and blocks, stiff weld interpolated by the env) with one change: the
timestep is 1/450 s (0.0022 instead of 0.002) so that exactly 30 substeps make one 15 Hz control step;
that is a third fewer substeps than 1/600 s, needed for 1000 env steps/s on one loaded core, and the
experts' success did not change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kisa_lerobot.sim.playtable.state import BLOCKS

TIMESTEP = 1.0 / 450.0
BLOCK_HALF = 0.025  # default block half-size (5 cm blocks)

# Fixture geometry the experts and the env rely on.
DESK_FRONT_Y = -0.2
SHELF_Z = 0.10  # top of the cabinet shelf ("slider" surface)
CABINET_FRONT_Y = 0.17
DOOR_Y = 0.16
DOOR_HALF_X = 0.15
DOOR_RANGE = 0.30
DOOR_KNOB = np.array([-0.15, 0.135, 0.22])  # knob centre at slider joint 0
DRAWER_RANGE = 0.20
DRAWER_FLOOR_Z = -0.09  # top of the drawer floor
DRAWER_KNOB = np.array([0.0, -0.2275, -0.06])  # knob centre with the drawer closed
BUTTON_POS = np.array([-0.40, 0.0])
BUTTON_TOP = 0.035  # top of the button cap when released
BUTTON_RANGE = 0.015
BUTTON_ON_DEPTH = 0.010  # pressing deeper than this toggles the LED ...
BUTTON_REARM_DEPTH = 0.004  # ... once it came back above this (hysteresis)
SWITCH_KNOB = np.array([0.37, 0.10, 0.024])  # knob centre at switch joint 0
SWITCH_RANGE = 0.06
SWITCH_FLIP = (
    SWITCH_RANGE / 2
)  # lightbulb on above the middle of the switch's travel, off below (CALVIN's rule)
# Bistable detents (like a toggle switch): past the middle of its travel the door and the switch are
# pushed on to the nearer end by a constant force, so after any task they rest at an end. Each flips
# exactly where its task completes (the door's 0.15 m of 0.3, the switch's middle, where CALVIN's
# switch turns its light on), so the detent never finishes a task that was not done. The drawer has
# none: like CALVIN's (a joint motor holding it with a 4 N force), it stays where it is released,
# held by dry friction, so a drawer let go short of the oracle's 0.12 m stays unopened.
DOOR_SNAP_FORCE = 3.0  # N
SWITCH_SNAP_FORCE = 0.4  # N
DRAWER_FRICTION = 3.0  # N, dry friction (frictionloss) of the drawer's slide
LED_POS = np.array([-0.465, -0.07, 0.02])
BULB_POS = np.array([0.20, 0.27, 0.45])

# Where blocks are sampled for each symbolic place: (x range, y range, support z). Drawer ranges are in
# the drawer's closed frame (add the drawer opening along -y).
PLACE_REGIONS = {
    "table": ((-0.18, 0.18), (-0.12, 0.06), 0.0),
    "slider_left": ((-0.22, -0.08), (0.23, 0.28), SHELF_Z),
    "slider_right": ((0.08, 0.22), (0.23, 0.28), SHELF_Z),
    "drawer": ((-0.15, 0.15), (-0.15, -0.07), DRAWER_FLOOR_Z),
}

# Hand: tcp = pad centre; pads (half 0.01 x 0.005 x 0.03) close along the hand's local y axis.
PAD_HALF = (0.01, 0.005, 0.03)
PAD_OPEN = 0.045
HAND_HOME = np.array([0.0, -0.05, 0.25])
HOME_YAW = np.pi / 2

LED_OFF_RGBA = (0.05, 0.18, 0.05, 1.0)
LED_ON_RGBA = (0.1, 1.0, 0.1, 1.0)
BULB_OFF_RGBA = (0.35, 0.35, 0.3, 1.0)
BULB_ON_RGBA = (1.0, 0.95, 0.2, 1.0)

DEFAULT_BLOCK_RGB = {"red": (0.85, 0.08, 0.08), "blue": (0.1, 0.2, 0.9), "pink": (1.0, 0.45, 0.75)}


@dataclass(frozen=True)
class BlockGeometry:
    shape: str = "box"  # "box" or "cylinder"
    size: float = 2 * BLOCK_HALF  # edge length (box) or diameter and height (cylinder)

    @property
    def half(self) -> float:
        return self.size / 2


def _box(name, pos, half, rgba, extra=""):
    p = " ".join(f"{v:.4f}" for v in pos)
    h = " ".join(f"{v:.4f}" for v in half)
    r = " ".join(f"{v:.3f}" for v in rgba)
    return f'<geom name="{name}" type="box" pos="{p}" size="{h}" rgba="{r}" {extra}/>'


def _block_xml(color: str, geom: BlockGeometry, rgb) -> str:
    r = " ".join(f"{v:.3f}" for v in rgb)
    if geom.shape == "box":
        g = f'type="box" size="{geom.half} {geom.half} {geom.half}"'
    else:
        g = f'type="cylinder" size="{geom.half} {geom.half}"'
    return (
        f'<body name="{color}_block" pos="0 0 {geom.half}"><freejoint name="{color}_block_joint"/>'
        f'<geom name="{color}_block" {g} mass="0.08" condim="4" rgba="{r} 1"/></body>'
    )


def build_mjcf(
    block_geoms: dict[str, BlockGeometry] | None = None,
    static_size: tuple[int, int] = (128, 128),
    block_rgb: dict[str, tuple[float, float, float]] | None = None,
    embodiment: str = "hand",
    textures: bool = False,
) -> str:
    """The scene as MJCF text. `block_geoms` picks each block's shape and size (default 5 cm boxes),
    `embodiment` the hand and static camera (embodiments.py); `textures` adds the furniture materials
    variation.py switches between at reset (unused by the training look, which needs none)."""
    from kisa_lerobot.sim.playtable.embodiments import get_embodiment, hand_xml

    emb = get_embodiment(embodiment)
    block_geoms = block_geoms or {c: BlockGeometry() for c in BLOCKS}
    block_rgb = block_rgb or DEFAULT_BLOCK_RGB
    off = max(256, *static_size)
    desk = (0.55, 0.4, 0.25, 1)
    wood = (0.45, 0.32, 0.2, 1)
    drawer = (0.35, 0.25, 0.15, 1)
    knob = (0.15, 0.15, 0.15, 1)
    vis = 'contype="0" conaffinity="0" group="1"'
    cab_y, cab_half_y = 0.265, 0.095
    cabinet = "".join(
        [
            _box("cabinet_base", (0, cab_y, 0.045), (0.32, cab_half_y, 0.045), wood),
            _box("shelf", (0, cab_y, 0.095), (0.30, cab_half_y, 0.005), desk),
            _box("cab_wall_l", (-0.31, cab_y, 0.26), (0.01, cab_half_y, 0.16), wood),
            _box("cab_wall_r", (0.31, cab_y, 0.26), (0.01, cab_half_y, 0.16), wood),
            _box("cab_back", (0, 0.35, 0.26), (0.30, 0.01, 0.16), wood),
            _box("cab_top", (0, cab_y, 0.43), (0.32, cab_half_y, 0.01), wood),
        ]
    )
    # Drawer in its closed frame: floor y in [-0.2, 0.02].
    dr = "".join(
        [
            _box("drawer_floor", (0, -0.09, -0.095), (0.22, 0.11, 0.005), drawer),
            _box("drawer_front", (0, -0.205, -0.07), (0.24, 0.005, 0.035), drawer),
            _box("drawer_back", (0, 0.015, -0.065), (0.22, 0.005, 0.025), drawer),
            _box("drawer_side_l", (-0.225, -0.09, -0.065), (0.005, 0.11, 0.025), drawer),
            _box("drawer_side_r", (0.225, -0.09, -0.065), (0.005, 0.11, 0.025), drawer),
            _box("drawer_knob", DRAWER_KNOB, (0.015, 0.0175, 0.012), knob),
        ]
    )
    door = "".join(
        [
            _box("door", (-0.15, DOOR_Y, 0.26), (DOOR_HALF_X, 0.005, 0.15), (0.55, 0.6, 0.65, 1)),
            _box("door_knob", DOOR_KNOB, (0.012, 0.02, 0.02), knob),
        ]
    )
    blocks = "".join(_block_xml(c, block_geoms[c], block_rgb[c]) for c in BLOCKS)
    bx, by = BUTTON_POS
    sx, sy, sz = SWITCH_KNOB
    hand = hand_xml(emb, HAND_HOME, f"{np.cos(HOME_YAW / 2)} 0 0 {np.sin(HOME_YAW / 2)}", PAD_OPEN)
    assets = TEXTURE_ASSETS if textures else ""
    return f"""
<mujoco model="playtable">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP:.10f}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality shadowsize="0" offsamples="0" numslices="16" numstacks="8"/>
    <global offwidth="{off}" offheight="{off}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.3 0.3 0.3" specular="0 0 0"/>
  </visual>
  <default>
    <geom friction="1 0.005 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
  </default>{assets}
  <worldbody>
    <light name="main" directional="true" pos="0 0 2" dir="0.15 0.3 -1" diffuse="0.7 0.7 0.7" specular="0 0 0"
      castshadow="false"/>
    <camera name="static" {emb.static_camera}/>
    {_box("desk", (0, 0.08, -0.015), (0.5, 0.28, 0.015), desk)}
    {cabinet}
    <geom name="button_base" type="cylinder" pos="{bx} {by} 0.005" size="0.035 0.005" rgba="0.2 0.2 0.2 1"/>
    <geom name="switch_rail" type="box" pos="{sx + 0.03} {sy} 0.001" size="0.05 0.006 0.001"
      rgba="0.2 0.2 0.2 1" {vis}/>
    <geom name="led" type="sphere" pos="{LED_POS[0]} {LED_POS[1]} {LED_POS[2]}" size="0.018"
      rgba="{" ".join(map(str, LED_OFF_RGBA))}" {vis}/>
    <geom name="bulb" type="sphere" pos="{BULB_POS[0]} {BULB_POS[1]} {BULB_POS[2]}" size="0.03"
      rgba="{" ".join(map(str, BULB_OFF_RGBA))}" {vis}/>
    <body name="drawer">
      <joint name="drawer_joint" type="slide" axis="0 -1 0" range="0 {DRAWER_RANGE}" damping="5"
        frictionloss="{DRAWER_FRICTION}"/>
      {dr}
    </body>
    <body name="door">
      <joint name="slider_joint" type="slide" axis="1 0 0" range="0 {DOOR_RANGE}" damping="5"/>
      {door}
    </body>
    <body name="button" pos="{bx} {by} 0">
      <joint name="button_joint" type="slide" axis="0 0 -1" range="0 {BUTTON_RANGE}" stiffness="300"
        damping="1"/>
      <geom name="button_cap" type="cylinder" pos="0 0 {BUTTON_TOP - 0.01}" size="0.025 0.01" mass="0.02"
        rgba="0.85 0.85 0.8 1"/>
    </body>
    <body name="switch" pos="{sx} {sy} {sz}">
      <joint name="switch_joint" type="slide" axis="1 0 0" range="0 {SWITCH_RANGE}" damping="2"/>
      <geom name="switch_knob" type="box" size="0.012 0.015 0.02" mass="0.02" rgba="0.9 0.9 0.9 1"/>
    </body>
    {blocks}
    {hand}
  </worldbody>
  <contact>
    <exclude body1="pad_l" body2="pad_r"/>
    <exclude body1="world" body2="drawer"/>
    <exclude body1="world" body2="door"/>
    <exclude body1="world" body2="button"/>
    <exclude body1="world" body2="switch"/>
  </contact>
  <equality>
    <weld body1="hand_mocap" body2="hand" solref="0.01 1" relpose="0 0 0 1 0 0 0"/>
  </equality>
  <actuator>
    <position name="pad_l_act" joint="pad_l_joint" kp="500" ctrlrange="0 {PAD_OPEN}" forcerange="-10 10"/>
    <position name="pad_r_act" joint="pad_r_joint" kp="500" ctrlrange="0 {PAD_OPEN}" forcerange="-10 10"/>
  </actuator>
</mujoco>
"""


# Furniture surface looks of the `furniture` variation (variation.TEXTURES; "plain" = no material).
# Textures multiply the geom's colour, so white-based textures keep the drawn colour.
TEXTURE_ASSETS = """
  <asset>
    <texture name="checker" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.72 0.72 0.72" width="64"
      height="64"/>
    <texture name="grain" type="2d" builtin="flat" mark="random" random="0.35" rgb1="1 1 1"
      markrgb="0.6 0.6 0.6" width="256" height="256"/>
    <material name="checker" texture="checker" texrepeat="10 10" texuniform="true"/>
    <material name="grain" texture="grain" texrepeat="2 2" texuniform="true"/>
  </asset>"""
FURNITURE_GEOMS = {
    "desk": ("desk", "shelf"),
    "drawer": ("drawer_floor", "drawer_front", "drawer_back", "drawer_side_l", "drawer_side_r"),
    "cabinet": ("cabinet_base", "cab_wall_l", "cab_wall_r", "cab_back", "cab_top"),
}


# The contact label of every colliding geom (state.FIXTURE_PARTS, the gripper; blocks are labelled
# by name): the parts of CALVIN's table body, link by link. The desk and the cabinet housing are
# CALVIN's base_link ("table"), the shelf its plank_link ("slider"), then the drawer, the sliding
# door, the button and the switch, each with its knob; palm and pads are the robot. Visual-only
# geoms (contype 0) never touch anything. tests/sim/test_oracle_parity.py checks that no colliding
# geom is missing.
CONTACT_LABELS = {
    "desk": "table",
    "cabinet_base": "table",
    "cab_wall_l": "table",
    "cab_wall_r": "table",
    "cab_back": "table",
    "cab_top": "table",
    "button_base": "table",
    "shelf": "slider",
    "drawer_floor": "drawer",
    "drawer_front": "drawer",
    "drawer_back": "drawer",
    "drawer_side_l": "drawer",
    "drawer_side_r": "drawer",
    "drawer_knob": "drawer",
    "door": "door",
    "door_knob": "door",
    "button_cap": "button",
    "switch_knob": "switch",
    "palm": "gripper",
    "pad_l": "gripper",
    "pad_r": "gripper",
}
