"""Playtable's embodiments: the hand the experts drive and the static camera that watches it.

`hand` is the training embodiment (a grey two-pad hand under a short wrist, the static camera in
front of the desk). `arm` is the second embodiment of the generalisation study (L3): other finger
geometry (narrower, thinner orange fingers with rounded tips), a white palm, a wrist and forearm
link in view, and the static camera moved 32 cm to the right, 8 cm closer, 7 cm lower and turned to
the scene. The kinematics the experts and the oracle rely on are shared (the tcp between the pads,
the 4.5 cm pad travel, the pads' 3 cm half height), so the same tasks, oracle and experts run on
both, and the colliding parts keep their names (palm, pad_l, pad_r) for the contact labels.
Everything else the `arm` adds is visual only. Select one with `PlaytableEnv(embodiment=...)` (or
`--embodiment` of kisa-playtable-demos, `--env.embodiment` of lerobot-eval); datasets record it as
LeRobot's `robot_type` (`playtable_<name>`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VIS = 'contype="0" conaffinity="0" group="1"'


@dataclass(frozen=True)
class Embodiment:
    name: str
    description: str
    pad_half: tuple[float, float, float]  # finger pad half-size (x, y = closing axis, z)
    pad_rgba: str
    palm: str  # the colliding palm geom's attributes (besides its name)
    hand_visuals: str  # visual-only geoms on the hand body (wrist, forearm)
    pad_visuals: str  # visual-only geoms on each pad body; "{side}" is +1 (pad_l) or -1 (pad_r)
    static_camera: str  # attributes of the static camera
    gripper_camera: str = 'pos="-0.04 0 0.045" xyaxes="0 -1 0 0.8 0 0.6" fovy="85"'

    @property
    def robot_type(self) -> str:
        return f"playtable_{self.name}"


def look_at(pos, target, fovy: float = 45.0) -> str:
    """Camera attributes (pos, xyaxes, fovy) of a camera at `pos` looking at `target`, level
    (its x axis horizontal)."""
    pos, target = np.asarray(pos, float), np.asarray(target, float)
    fwd = (target - pos) / np.linalg.norm(target - pos)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    xy = " ".join(f"{v:.4f}" for v in (*x, *y))
    return f'pos="{" ".join(f"{v:.4f}" for v in pos)}" xyaxes="{xy}" fovy="{fovy:g}"'


EMBODIMENTS: dict[str, Embodiment] = {
    "hand": Embodiment(
        name="hand",
        description="grey palm, two black box pads, short wrist; static camera in front of the desk",
        pad_half=(0.01, 0.005, 0.03),
        pad_rgba="0.2 0.2 0.2 1",
        palm='type="box" pos="0 0 0.042" size="0.015 0.06 0.012" rgba="0.3 0.3 0.35 1"',
        hand_visuals=f'<geom name="wrist" type="cylinder" pos="0 0 0.1" size="0.012 0.045" '
        f'rgba="0.5 0.5 0.55 1" {VIS}/>',
        pad_visuals="",
        static_camera='pos="0 -1.1 0.95" xyaxes="1 0 0 0 0.62 0.785" fovy="45"',
    ),
    "arm": Embodiment(
        name="arm",
        description="white palm, narrow orange fingers with rounded tips, blue wrist and a forearm link; "
        "static camera 32 cm right, 8 cm closer, 7 cm lower, turned to the scene",
        pad_half=(0.007, 0.004, 0.03),
        pad_rgba="0.95 0.45 0.1 1",
        palm='type="box" pos="0 0 0.046" size="0.02 0.06 0.016" rgba="0.92 0.92 0.9 1"',
        hand_visuals=(
            f'<geom name="wrist" type="cylinder" pos="0 0 0.082" size="0.026 0.02" rgba="0.15 0.2 0.5 1" {VIS}/>'
            f'<geom name="forearm" type="capsule" fromto="0 0 0.11 0 0 0.25" size="0.019" '
            f'rgba="0.92 0.92 0.9 1" {VIS}/>'
            f'<geom name="elbow" type="sphere" pos="0 0 0.26" size="0.028" rgba="0.15 0.2 0.5 1" {VIS}/>'
        ),
        pad_visuals=(
            '<geom name="fingertip_{name}" type="capsule" fromto="0 {y} -0.027 0 {y} 0.02" size="0.005" '
            f'rgba="0.7 0.28 0.05 1" {VIS}/>'
        ),
        static_camera=look_at((0.32, -1.02, 0.88), (0.0, 0.1, 0.02)),
    ),
}


def get_embodiment(name: str) -> Embodiment:
    if name not in EMBODIMENTS:
        raise ValueError(f"Unknown Playtable embodiment {name!r}; use one of {sorted(EMBODIMENTS)}.")
    return EMBODIMENTS[name]


def hand_xml(emb: Embodiment, home, quat: str, pad_open: float) -> str:
    """The mocap target and the free hand welded to it, with the embodiment's palm, pads, visuals and
    wrist camera."""
    hx, hy, hz = home
    px, pyy, pz = emb.pad_half
    pad_extra = f'condim="4" mass="0.05" rgba="{emb.pad_rgba}"'

    def pad(name: str, side: int) -> str:
        vis = emb.pad_visuals.format(name=name, y=f"{side * pyy:.4f}") if emb.pad_visuals else ""
        axis = "0 1 0" if side > 0 else "0 -1 0"
        return (
            f'<body name="pad_{name}" pos="0 {side * pyy} 0" gravcomp="1">\n'
            f'        <joint name="pad_{name}_joint" type="slide" axis="{axis}" range="0 {pad_open}" damping="50" '
            f'armature="0.001"/>\n'
            f'        <geom name="pad_{name}" type="box" size="{px} {pyy} {pz}" {pad_extra}/>{vis}\n'
            "      </body>"
        )

    return f"""<body name="hand_mocap" mocap="true" pos="{hx} {hy} {hz}" quat="{quat}"/>
    <body name="hand" pos="{hx} {hy} {hz}" quat="{quat}" gravcomp="1">
      <freejoint name="hand_joint"/>
      <inertial pos="0 0 0.05" mass="0.5" diaginertia="0.002 0.002 0.002"/>
      <geom name="palm" {emb.palm}/>
      {emb.hand_visuals}
      <camera name="gripper" {emb.gripper_camera}/>
      {pad("l", 1)}
      {pad("r", -1)}
    </body>"""
