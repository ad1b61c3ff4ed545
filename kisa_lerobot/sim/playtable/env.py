"""`PlaytableEnv`: the gymnasium env of the Playtable benchmark (registered as "Playtable-v0").

Control: 15 Hz. An action is CALVIN's rel_action: 7 numbers in [-1, 1]; dpos * 0.02 m and deuler *
0.05 rad per control step, applied to the hand's *current* pose (as CALVIN applies rel actions to the
measured tcp pose, so pushing against a fixture cannot wind the target up), and the gripper (< 0
close, >= 0 open; binarised like CALVIN's). The mocap target is moved linearly through the substeps
of the control step (ARCHITECTURE.md 13: jumping it once per step spikes hand accelerations and
makes grasps slip). Roll and pitch of the hand are limited to +-0.5 rad and the tcp to a workspace
box, so a policy cannot fold the hand into the desk.

The env tracks a list of tasks (`reset(options={"tasks": [...]})`): after every step it asks the
oracle (tasks.task_success) whether the current subtask is done between the scene at that subtask's
start and now, and then moves on, as CALVIN's evaluation does.
"""

from __future__ import annotations

import os
import time
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

from kisa_lerobot.sim.playtable import scene as S  # noqa: E402
from kisa_lerobot.sim.playtable import variation as V  # noqa: E402
from kisa_lerobot.sim.playtable.embodiments import get_embodiment  # noqa: E402
from kisa_lerobot.sim.playtable.state import (  # noqa: E402
    ACTION_DIM,
    BLOCKS,
    BUTTON,
    DRAWER,
    FIXTURE_PARTS,
    GREEN_LED,
    GRIPPER,
    LIGHTBULB,
    ROBOT_OBS_DIM,
    SCENE_OBS_DIM,
    SLIDER,
    SWITCH,
    SceneInfo,
    SymbolicState,
)

CONTROL_HZ = 15
SUBSTEPS = round(1.0 / (CONTROL_HZ * S.TIMESTEP))  # 30 physics steps per control step
INTERP_CHUNKS = 6  # the mocap target moves in 6 linear increments (5 substeps each) per control step
POS_SCALE = 0.02  # m per step at |a| = 1 (CALVIN: dpos x 50)
ROT_SCALE = 0.05  # rad per step at |a| = 1 (CALVIN: deuler x 20)
MAX_TILT = 0.5  # |roll|, |pitch| limit of the hand (rad)
WORKSPACE_LO = np.array([-0.55, -0.55, -0.12])
WORKSPACE_HI = np.array([0.55, 0.45, 0.5])
SETTLE_STEPS = 150  # substeps of settling after placing objects (0.25 s)
_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def partway_drawer_range(state: SymbolicState) -> tuple[float, float]:
    """Where a chain's previous task can leave the drawer on `state`'s side of its range with the
    next drawer task's whole oracle threshold still ahead: closed, at most DRAWER_RANGE - DRAWER_DELTA
    open (open_drawer can still succeed); open, at least DRAWER_DELTA (close_drawer can). A policy's
    drawer task ends where the oracle fires, part-way, not at the end stop the experts drive to."""
    from kisa_lerobot.sim.playtable.tasks import DRAWER_DELTA

    if state.drawer == "closed":
        return 0.0, S.DRAWER_RANGE - DRAWER_DELTA
    return DRAWER_DELTA, S.DRAWER_RANGE


def drawer_start(state: SymbolicState, position: float | None = None) -> float:
    """The drawer's joint position at reset: the end of its range `state` names, or `position` (m),
    which must lie in `partway_drawer_range(state)`."""
    if position is None:
        return 0.0 if state.drawer == "closed" else S.DRAWER_RANGE
    lo, hi = partway_drawer_range(state)
    if not lo <= float(position) <= hi:
        raise ValueError(
            f"options['drawer_position'] {position} m is outside [{lo:.3f}, {hi:.3f}], where a "
            f"{state.drawer} drawer can start with a whole drawer task ahead; pick a position in that "
            "range or leave the option out (the end of the range)."
        )
    return float(position)


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """MuJoCo (w, x, y, z) quaternion -> extrinsic xyz euler (roll, pitch, yaw), scipy's "xyz"."""
    w, x, y, z = q
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def euler_to_quat(e: np.ndarray) -> np.ndarray:
    """Extrinsic xyz euler (roll, pitch, yaw) -> MuJoCo (w, x, y, z) quaternion."""
    cr, sr = np.cos(e[0] / 2), np.sin(e[0] / 2)
    cp, sp = np.cos(e[1] / 2), np.sin(e[1] / 2)
    cy, sy = np.cos(e[2] / 2), np.sin(e[2] / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


class Cameras:
    """The env's cameras rendered through one offscreen GL context and one MjrContext, each read back at
    its exact size into a fresh array. Pixel-identical to one `mujoco.Renderer` per camera, with less CPU
    (no context switch, one flip copy instead of two) and half the GL memory."""

    def __init__(self, model: mujoco.MjModel, sizes: dict[str, tuple[int, int]]):
        self.model = model
        self._mjr = None
        gl_context = getattr(mujoco, "GLContext", None)  # absent when MUJOCO_GL disables rendering
        if gl_context is None:
            raise mujoco.FatalError("no OpenGL backend is enabled")
        self._gl = gl_context(model.vis.global_.offwidth, model.vis.global_.offheight)
        self._gl.make_current()
        self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr)
        self._scene = mujoco.MjvScene(model, maxgeom=10000)  # mujoco.Renderer's default
        self._option = mujoco.MjvOption()
        self._views = {}
        for name, (h, w) in sizes.items():
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = model.camera(name).id
            self._views[name] = (cam, mujoco.MjrRect(0, 0, w, h), np.empty((h, w, 3), np.uint8))

    def render(self, data: mujoco.MjData, name: str) -> np.ndarray:
        cam, rect, buf = self._views[name]
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, self._scene
        )
        mujoco.mjr_render(rect, self._scene, self._mjr)
        mujoco.mjr_readPixels(buf, None, rect, self._mjr)
        return buf[::-1].copy()  # OpenGL rows run bottom-up

    def close(self) -> None:
        """Free the MjrContext while its GL context is current, then the GL context."""
        if self._mjr is not None:
            with self._gl.as_current():
                self._mjr.free()
            self._gl.free()
        self._mjr = None

    def __del__(self):
        self.close()


class PlaytableEnv(gym.Env):
    """CALVIN-like tabletop: drawer, sliding door, button + LED, switch + lightbulb, three blocks."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}

    def __init__(
        self,
        static_size: int | tuple[int, int] = 128,
        gripper_camera: bool = True,
        render: bool = True,
        variation: V.SceneVariation | str | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = "rgb_array",
        embodiment: str = "hand",
    ):
        """`variation`: a SceneVariation or a level name of variation.LEVELS (e.g. "shades",
        "shapes+placement", "all"; default none: the training look); `embodiment`: the hand and
        static camera of embodiments.EMBODIMENTS ("hand", the training one, or "arm")."""
        h, w = (static_size, static_size) if isinstance(static_size, int) else tuple(static_size)
        if not (16 <= h <= 200 and 16 <= w <= 200):
            raise ValueError(f"static_size {(h, w)} is out of range; use 16..200 pixels per side.")
        self.static_size = (h, w)
        self.gripper_camera = gripper_camera and render
        self.render_images = render
        if isinstance(variation, str):
            variation = V.variation_level(variation)
        self.variation = variation or V.SceneVariation()
        self.embodiment = get_embodiment(embodiment)
        # The variation's own seed stream (variation.py): reset(seed=s) restarts it from s.
        self._variation_seed = np.random.SeedSequence()
        self._variation_resets = 0
        self.scene_draw: V.SceneDraw | None = None
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self._models: dict[tuple, tuple[mujoco.MjModel, dict]] = {}
        self._geom_key: tuple | None = None
        self._cameras: Cameras | None = None
        # Benchmarks set this to {} to accumulate CPU seconds (all threads) per stage of step(); None = off.
        self.stage_cpu: dict[str, float] | None = None
        self._load_model({c: S.BlockGeometry() for c in BLOCKS})

        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        pixels = {"static": spaces.Box(0, 255, (h, w, 3), np.uint8)}
        if self.gripper_camera:
            pixels["gripper"] = spaces.Box(0, 255, (84, 84, 3), np.uint8)
        obs = {
            "agent_pos": spaces.Box(-np.inf, np.inf, (ROBOT_OBS_DIM,), np.float32),
            "environment_state": spaces.Box(-np.inf, np.inf, (SCENE_OBS_DIM,), np.float32),
        }
        if render:
            obs["pixels"] = spaces.Dict(pixels)
        self.observation_space = spaces.Dict(obs)

        self._tasks: list[str] = []
        self._instruction_mode = "chain"
        self._phrasing = "eval"
        self._subtask_index = 0
        self._start_info: SceneInfo | None = None
        self._completed: list[tuple[str, int]] = []
        self._steps = 0
        self._led = False
        self._bulb = False
        self._button_armed = True
        self._gripper_action = 1.0

    # ------------------------------------------------------------------ model
    def _load_model(self, block_geoms: dict[str, S.BlockGeometry]) -> None:
        key = tuple((c, block_geoms[c].shape, round(block_geoms[c].size, 5)) for c in BLOCKS)
        if key == self._geom_key:
            return
        if key not in self._models:
            xml = S.build_mjcf(
                block_geoms,
                self.static_size,
                embodiment=self.embodiment.name,
                textures=self.variation.needs_textures,
            )
            m = mujoco.MjModel.from_xml_string(xml)
            ids = self._index(m)
            # The compiled camera pose: appearance jitter is applied relative to it, never cumulatively.
            ids["base_cam"] = (m.cam_pos[ids["cam_static"]].copy(), m.cam_quat[ids["cam_static"]].copy())
            self._models[key] = (m, ids)
        self.model, self.ids = self._models[key]
        self.data = mujoco.MjData(self.model)
        self.block_geoms = dict(block_geoms)
        self._geom_key = key
        self._close_renderers()
        if self.render_images:
            sizes = {"static": self.static_size}
            if self.gripper_camera:
                sizes["gripper"] = (84, 84)
            try:
                self._cameras = Cameras(self.model, sizes)
            except (mujoco.FatalError, ImportError) as e:
                raise RuntimeError(
                    f"MuJoCo could not create an offscreen OpenGL context ({e}). Set MUJOCO_GL=egl (or osmesa) "
                    f"before mujoco is first imported (now MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}), or pass "
                    "render=False for physics only."
                ) from e

    @staticmethod
    def _index(m: mujoco.MjModel) -> dict:
        def jq(name):
            return int(m.jnt_qposadr[m.joint(name).id])

        def jv(name):
            return int(m.jnt_dofadr[m.joint(name).id])

        ids = {
            "hand": m.body("hand").id,
            "mocap": int(m.body_mocapid[m.body("hand_mocap").id]),
            "hand_q": jq("hand_joint"),
            "hand_v": jv("hand_joint"),
            "pad_l": jq("pad_l_joint"),
            "pad_r": jq("pad_r_joint"),
            "slider": jq("slider_joint"),
            "drawer": jq("drawer_joint"),
            "button": jq("button_joint"),
            "switch": jq("switch_joint"),
            "slider_v": jv("slider_joint"),
            "drawer_v": jv("drawer_joint"),
            "switch_v": jv("switch_joint"),
            "led_geom": m.geom("led").id,
            "bulb_geom": m.geom("bulb").id,
            "cam_static": m.camera("static").id,
            "furniture": {k: [m.geom(n).id for n in names] for k, names in S.FURNITURE_GEOMS.items()},
            "materials": {t: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, t) for t in V.TEXTURES},
            "light": m.light("main").id,
        }
        for c in BLOCKS:
            ids[f"{c}_body"] = m.body(f"{c}_block").id
            ids[f"{c}_q"] = jq(f"{c}_block_joint")
            ids[f"{c}_v"] = jv(f"{c}_block_joint")
            ids[f"{c}_geom"] = m.geom(f"{c}_block").id
        # Contact label per geom: -1 = not reported; else index into `labels`.
        labels = [*FIXTURE_PARTS, GRIPPER, *[f"{c}_block" for c in BLOCKS]]
        geom_label = -np.ones(m.ngeom, dtype=np.int64)
        for gname, lab in S.CONTACT_LABELS.items():
            geom_label[m.geom(gname).id] = labels.index(lab)
        for c in BLOCKS:
            geom_label[m.geom(f"{c}_block").id] = labels.index(f"{c}_block")
        ids["labels"] = labels
        ids["geom_label"] = geom_label
        ids["block_geom_ids"] = {m.geom(f"{c}_block").id: c for c in BLOCKS}
        ids["gripper_label"] = labels.index(GRIPPER)
        return ids

    def _close_renderers(self) -> None:
        if self._cameras is not None:
            self._cameras.close()
        self._cameras = None

    def close(self) -> None:
        self._close_renderers()

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {
            "initial_state",
            "tasks",
            "instruction_mode",
            "phrasing",
            "max_episode_steps",
            "drawer_position",
        }
        if unknown:
            raise ValueError(
                f"Unknown reset options {sorted(unknown)}; use initial_state, tasks, instruction_mode, "
                "phrasing, max_episode_steps, drawer_position."
            )
        rng = self.np_random
        if seed is not None:
            self._variation_seed, self._variation_resets = (
                np.random.SeedSequence([seed, V.VARIATION_STREAM]),
                0,
            )
        draw_seed = np.random.SeedSequence(self._variation_seed.entropy, spawn_key=(self._variation_resets,))
        self._variation_resets += 1
        self.scene_draw = V.sample_variation(self.variation, draw_seed)
        self._load_model(self.scene_draw.block_geoms)
        self._apply_appearance(self.scene_draw.appearance)
        state = options.get("initial_state")
        if state is None:
            from kisa_lerobot.sim.playtable.initial_states import sample_initial_state

            state = sample_initial_state(rng)
        if not isinstance(state, SymbolicState):
            raise TypeError(f"options['initial_state'] must be a SymbolicState, got {type(state).__name__}.")
        self._place(state, rng, drawer_start(state, options.get("drawer_position")))

        tasks = list(options.get("tasks") or [])
        if tasks:
            from kisa_lerobot.sim.playtable.tasks import get_task

            for t in tasks:
                get_task(t)  # raises a KeyError naming the valid tasks
        mode = options.get("instruction_mode", "chain")
        if mode not in ("chain", "subtask"):
            raise ValueError(f"instruction_mode must be 'chain' or 'subtask', got {mode!r}.")
        phrasing = options.get("phrasing", "eval")
        if phrasing not in ("eval", "train"):
            raise ValueError(f"phrasing must be 'eval' (held out) or 'train', got {phrasing!r}.")
        if "max_episode_steps" in options:
            self.max_episode_steps = options["max_episode_steps"]
        self._tasks, self._instruction_mode, self._phrasing = tasks, mode, phrasing
        self._subtask_index, self._completed, self._steps = 0, [], 0
        self._start_info = self.scene_info() if tasks else None
        self.symbolic_state = state
        return self._obs(), self._info(False)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,):
            raise ValueError(
                f"Playtable action must have shape ({ACTION_DIM},) (dpos xyz, deuler xyz, gripper), got {a.shape}."
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"Playtable action contains non-finite values: {a.tolist()}.")
        a = np.clip(a, -1.0, 1.0)
        t = self._lap(None, 0.0)
        self._apply_action(a)
        t = self._lap("physics", t)
        self._steps += 1
        just_done = False
        if self._tasks and self._subtask_index < len(self._tasks):
            from kisa_lerobot.sim.playtable.tasks import task_success

            now = self.scene_info()
            if task_success(self._tasks[self._subtask_index], self._start_info, now):
                self._completed.append((self._tasks[self._subtask_index], self._steps))
                self._subtask_index += 1
                self._start_info = now
                just_done = True
        self._lap("oracle", t)
        success = bool(self._tasks) and self._subtask_index == len(self._tasks)
        truncated = self.max_episode_steps is not None and self._steps >= self.max_episode_steps
        return (
            self._obs(),
            0.0 + float(just_done),
            success,
            bool(truncated and not success),
            self._info(just_done),
        )

    def render(self):
        return self._render_static()

    def _lap(self, stage: str | None, t0: float) -> float:
        """Add the CPU time since `t0` to `stage_cpu[stage]` and return the clock (no-op when off)."""
        if self.stage_cpu is None:
            return 0.0
        t = time.process_time()
        if stage is not None:
            self.stage_cpu[stage] = self.stage_cpu.get(stage, 0.0) + t - t0
        return t

    # ------------------------------------------------------------------ task tracking
    def task_description(self) -> str:
        """What the policy is told: the whole chain ("chain" mode) or the current subtask ("subtask"),
        in the held-out evaluation phrasings unless reset with phrasing="train"."""
        if not self._tasks:
            return ""
        from kisa_lerobot.sim.playtable.chains import current_instruction

        return current_instruction(self._tasks, self._subtask_index, self._instruction_mode, self._phrasing)

    @property
    def subtask_index(self) -> int:
        return self._subtask_index

    @property
    def tasks(self) -> list[str]:
        return list(self._tasks)

    def _info(self, just_done: bool) -> dict:
        return {
            "is_success": bool(self._tasks) and self._subtask_index == len(self._tasks),
            "subtask_index": self._subtask_index,
            "completed_subtasks": [t for t, _ in self._completed],
            "completed_steps": [s for _, s in self._completed],
            "subtask_success": just_done,
        }

    # ------------------------------------------------------------------ physics
    def _apply_action(self, a: np.ndarray) -> None:
        m, d, ids = self.model, self.data, self.ids
        hand_pos = d.xpos[ids["hand"]]
        euler = quat_to_euler(d.xquat[ids["hand"]])
        target = np.clip(hand_pos + a[:3] * POS_SCALE, WORKSPACE_LO, WORKSPACE_HI)
        te = euler + a[3:6] * ROT_SCALE
        te[:2] = np.clip(te[:2], -MAX_TILT, MAX_TILT)
        tq = euler_to_quat(te)
        mid = ids["mocap"]
        p0, q0 = d.mocap_pos[mid].copy(), d.mocap_quat[mid].copy()
        if np.dot(q0, tq) < 0:
            tq = -tq
        self._gripper_action = 1.0 if a[6] >= 0 else -1.0
        d.ctrl[:] = S.PAD_OPEN if a[6] >= 0 else 0.0
        n = SUBSTEPS // INTERP_CHUNKS
        for k in range(1, INTERP_CHUNKS + 1):
            f = k / INTERP_CHUNKS
            d.mocap_pos[mid] = p0 + f * (target - p0)
            q = q0 + f * (tq - q0)
            d.mocap_quat[mid] = q / np.linalg.norm(q)
            mujoco.mj_step(m, d, nstep=n)
            self._update_switches()
        # mj_step leaves positions / contacts of the last substep's start; recompute them for the current
        # state so observations, the oracle and the next action's base are exactly those a restored
        # state (set_state) gives. mj_forward does not touch the solver warm start.
        mujoco.mj_forward(m, d)

    def _update_switches(self) -> None:
        d, ids = self.data, self.ids
        for q, v, rng_, force in (
            (ids["slider"], ids["slider_v"], S.DOOR_RANGE, S.DOOR_SNAP_FORCE),
            (ids["switch"], ids["switch_v"], S.SWITCH_RANGE, S.SWITCH_SNAP_FORCE),
        ):
            d.qfrc_applied[v] = force if d.qpos[q] > rng_ / 2 else -force
        depth = d.qpos[ids["button"]]
        if self._button_armed and depth > S.BUTTON_ON_DEPTH:
            self._led = not self._led
            self._button_armed = False
            self._set_light_colors()
        elif not self._button_armed and depth < S.BUTTON_REARM_DEPTH:
            self._button_armed = True
        bulb = bool(d.qpos[ids["switch"]] > S.SWITCH_FLIP)
        if bulb != self._bulb:
            self._bulb = bulb
            self._set_light_colors()

    def _set_light_colors(self) -> None:
        self.model.geom_rgba[self.ids["led_geom"]] = S.LED_ON_RGBA if self._led else S.LED_OFF_RGBA
        self.model.geom_rgba[self.ids["bulb_geom"]] = S.BULB_ON_RGBA if self._bulb else S.BULB_OFF_RGBA

    def _apply_appearance(self, app: V.Appearance) -> None:
        m, ids = self.model, self.ids
        for c in BLOCKS:
            m.geom_rgba[ids[f"{c}_geom"], :3] = app.block_rgb[c]
        material = ids["materials"].get(app.texture, -1)
        for part, rgb in (("desk", app.desk_rgb), ("drawer", app.drawer_rgb), ("cabinet", app.cabinet_rgb)):
            for g in ids["furniture"][part]:
                m.geom_rgba[g, :3] = rgb
                m.geom_matid[g] = material
        m.light_dir[ids["light"]] = np.asarray(app.light_dir) / np.linalg.norm(app.light_dir)
        m.light_diffuse[ids["light"]] = app.light_diffuse
        m.vis.headlight.ambient[:] = app.ambient
        pos0, quat0 = ids["base_cam"]
        cam = ids["cam_static"]
        m.cam_pos[cam] = pos0 + np.asarray(app.camera_dpos)
        dq = euler_to_quat(np.asarray(app.camera_dangle))
        out = np.empty(4)
        mujoco.mju_mulQuat(out, dq, quat0)
        m.cam_quat[cam] = out

    def _place(self, state: SymbolicState, rng: np.random.Generator, drawer: float) -> None:
        """Fixtures per `state` (the drawer at `drawer` m); blocks at seeded continuous poses inside
        their places."""
        m, d, ids = self.model, self.data, self.ids
        mujoco.mj_resetData(m, d)
        d.qpos[ids["slider"]] = 0.0 if state.slider == "left" else S.DOOR_RANGE
        d.qpos[ids["drawer"]] = drawer
        d.qpos[ids["switch"]] = S.SWITCH_RANGE if state.lightbulb else 0.0
        self._led, self._bulb, self._button_armed = bool(state.led), bool(state.lightbulb), True
        self._set_light_colors()
        self._gripper_action = 1.0
        # Hand at a jittered home pose, open (outside the training jitter under the placement level).
        draw = self.scene_draw
        if draw is not None and draw.hand_offset_band is not None:
            home = S.HAND_HOME + V.offset_in_band(rng, draw.hand_offset_band, 3)
            yaw = S.HOME_YAW + V.offset_in_band(rng, draw.hand_yaw_band or (0.2, 0.2), 1)[0]
        else:
            home = S.HAND_HOME + rng.uniform(-0.03, 0.03, 3)
            yaw = S.HOME_YAW + rng.uniform(-0.2, 0.2)
        hq = euler_to_quat(np.array([0.0, 0.0, yaw]))
        d.qpos[ids["hand_q"] : ids["hand_q"] + 3] = home
        d.qpos[ids["hand_q"] + 3 : ids["hand_q"] + 7] = hq
        d.mocap_pos[ids["mocap"]] = home
        d.mocap_quat[ids["mocap"]] = hq
        d.qpos[ids["pad_l"]] = d.qpos[ids["pad_r"]] = S.PAD_OPEN
        d.ctrl[:] = S.PAD_OPEN
        placed: dict[str, list[np.ndarray]] = {}
        for c in BLOCKS:
            place = state.block_place(c)
            if place not in S.PLACE_REGIONS:
                raise ValueError(
                    f"Block place {place!r} of the {c} block is not one of {list(S.PLACE_REGIONS)}."
                )
            (x0, x1), (y0, y1), z = S.PLACE_REGIONS[place]
            others = placed.setdefault(place, [])
            half = self.block_geoms[c].half
            band = (draw.place_bands or {}).get(place) if draw is not None else None
            for _ in range(200):
                if band is not None:
                    xy = V.sample_in_band(rng, *band)
                else:
                    xy = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
                if all(self._apart(xy, o, place) for o in others):
                    break
            else:  # region too crowded for rejection sampling: spread along x
                xy = np.array([x0 + (x1 - x0) * len(others) / 2.0, (y0 + y1) / 2])
            others.append(xy)
            if place == "drawer":
                xy = xy + np.array([0.0, -drawer])
            yaw_b = rng.uniform(-np.pi / 4, np.pi / 4)
            q = ids[f"{c}_q"]
            d.qpos[q : q + 3] = (xy[0], xy[1], z + half + 0.0005)
            d.qpos[q + 3 : q + 7] = euler_to_quat(np.array([0.0, 0.0, yaw_b]))
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=SETTLE_STEPS)
        mujoco.mj_forward(m, d)
        self._update_switches()

    @staticmethod
    def _apart(xy: np.ndarray, other: np.ndarray, place: str) -> bool:
        """Two blocks far enough apart; on the table also out of each other's push lane (or 17 cm
        apart along it), so every push task of a start state can move its block 10 cm without
        ending against another block."""
        d = np.abs(xy - other)
        if place != "table":
            return bool(np.hypot(*d) > 0.085)
        return bool(np.hypot(*d) > 0.085 and (d[1] > 0.075 or d[0] > 0.17))

    # ------------------------------------------------------------------ observations
    def robot_obs(self) -> np.ndarray:
        d, ids = self.data, self.ids
        out = np.empty(ROBOT_OBS_DIM)
        out[0:3] = d.xpos[ids["hand"]]
        out[3:6] = quat_to_euler(d.xquat[ids["hand"]])
        out[6] = d.qpos[ids["pad_l"]] + d.qpos[ids["pad_r"]]
        out[7] = self._gripper_action
        return out

    def scene_obs(self) -> np.ndarray:
        d, ids = self.data, self.ids
        out = np.empty(SCENE_OBS_DIM)
        out[SLIDER] = d.qpos[ids["slider"]]
        out[DRAWER] = d.qpos[ids["drawer"]]
        out[BUTTON] = d.qpos[ids["button"]]
        out[SWITCH] = d.qpos[ids["switch"]]
        out[LIGHTBULB] = float(self._bulb)
        out[GREEN_LED] = float(self._led)
        for i, c in enumerate(BLOCKS):
            b = ids[f"{c}_body"]
            out[6 + 6 * i : 9 + 6 * i] = d.xpos[b]
            out[9 + 6 * i : 12 + 6 * i] = quat_to_euler(d.xquat[b])
        return out

    def contacts(self) -> tuple[dict[str, frozenset[str]], frozenset[str]]:
        """(per block, the labels touching it; the labels touching the gripper), from MuJoCo's
        contacts. Labels: state.FIXTURE_PARTS, "gripper", "<color>_block"."""
        d, ids = self.data, self.ids
        out: dict[str, set[str]] = {c: set() for c in BLOCKS}
        gripper: set[str] = set()
        n = d.ncon
        if n:
            g = d.contact.geom[:n]
            dist = d.contact.dist[:n]
            lab = ids["geom_label"]
            labels = ids["labels"]
            bg = ids["block_geom_ids"]
            grip = ids["gripper_label"]
            for (g1, g2), dd in zip(g, dist, strict=True):
                if dd > 1e-3:
                    continue
                for a, b in ((g1, g2), (g2, g1)):
                    if lab[b] < 0:
                        continue
                    if a in bg:
                        out[bg[a]].add(labels[lab[b]])
                    if lab[a] == grip and lab[b] != grip:
                        gripper.add(labels[lab[b]])
        return {c: frozenset(v) for c, v in out.items()}, frozenset(gripper)

    def block_contacts(self) -> dict[str, frozenset[str]]:
        """For each block, the labels touching it (fixture parts, "gripper", other blocks)."""
        return self.contacts()[0]

    def block_velocities(self) -> dict[str, np.ndarray]:
        """Each block's linear and angular velocity in the world frame (6 numbers: m/s, rad/s), as
        pybullet's getBaseVelocity reports them to CALVIN's stack / unstack rules."""
        d, ids = self.data, self.ids
        out = {}
        for c in BLOCKS:
            v = ids[f"{c}_v"]
            rot = d.xmat[ids[f"{c}_body"]].reshape(3, 3)  # a free joint's angular velocity is local
            out[c] = np.concatenate([d.qvel[v : v + 3], rot @ d.qvel[v + 3 : v + 6]])
        return out

    def scene_info(self) -> SceneInfo:
        blocks, gripper = self.contacts()
        return SceneInfo(
            scene_obs=self.scene_obs(),
            robot_obs=self.robot_obs(),
            contacts=blocks,
            gripper_contacts=gripper,
            block_velocities=self.block_velocities(),
        )

    def _render_static(self) -> np.ndarray:
        return self._cameras.render(self.data, "static")

    def _obs(self) -> dict:
        t = self._lap(None, 0.0)
        obs = {
            "agent_pos": self.robot_obs().astype(np.float32),
            "environment_state": self.scene_obs().astype(np.float32),
        }
        t = self._lap("state_obs", t)
        if self.render_images:
            pix = {"static": self._render_static()}
            t = self._lap("render_static", t)
            if self.gripper_camera:
                pix["gripper"] = self._cameras.render(self.data, "gripper")
                self._lap("render_gripper", t)
            obs["pixels"] = pix
        return obs

    # ------------------------------------------------------------------ exact replay
    def get_state(self) -> np.ndarray:
        """Physics (mjSTATE_INTEGRATION, includes the solver warm start) + the LED / bulb latches."""
        size = mujoco.mj_stateSize(self.model, _STATE_SPEC)
        phys = np.empty(size)
        mujoco.mj_getState(self.model, self.data, phys, _STATE_SPEC)
        extra = [float(self._led), float(self._bulb), float(self._button_armed), self._gripper_action]
        return np.concatenate([phys, extra])

    def set_state(self, state: np.ndarray) -> None:
        size = mujoco.mj_stateSize(self.model, _STATE_SPEC)
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (size + 4,):
            raise ValueError(
                f"Playtable state must have {size + 4} values (from get_state() of the same scene geometry), "
                f"got shape {state.shape}."
            )
        mujoco.mj_setState(self.model, self.data, state[:size], _STATE_SPEC)
        self._led, self._bulb, self._button_armed = (
            bool(state[size]),
            bool(state[size + 1]),
            bool(state[size + 2]),
        )
        self._gripper_action = float(state[size + 3])
        self._set_light_colors()
        mujoco.mj_forward(self.model, self.data)


ENV_ID = "Playtable-v0"
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="kisa_lerobot.sim.playtable.env:PlaytableEnv")
