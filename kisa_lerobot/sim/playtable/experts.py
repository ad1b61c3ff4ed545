"""Scripted experts for the 34 Playtable tasks, driven by privileged state (model / data of the env).

Each expert is a short list of phases (move to a pose, wait with the gripper open or closed) planned
from the scene when it first acts; a phase's target is either frozen when the phase starts or tracked
every step (e.g. a descending grasp follows the block). Actions are the env's own 7-d rel actions, so
demos recorded from the experts are exactly what a policy must reproduce.

Chains: the demo generator and the evaluation switch to the next expert on the very step the oracle
reports a task, and the next task's oracle compares against that instant. So the motions are shaped
for the oracle to fire when the scene matches the task's symbolic effect: a rotated block is let go in
the air and is reported once it lands; a pushed block gets a last full-speed strike and slides past
10 cm on its own, off the pusher; an unstacked block is nudged over the edge and tips off by itself.
A drawer or door is driven into its end stop (the hand aims past it): a task after its opposite
starts where the last oracle fired, part-way, and its own threshold then lies millimetres from the stop.
Every expert first rises with the gripper as it was (closing at once could grab a block just released
between the pads). Oracles that need "gripper not touching the block at the start" (lift, push into
drawer) then hold on the next task.

Variation, so that demonstrations differ: a per-demo speed (fraction of the 2 cm / step maximum),
grasp offsets of a few millimetres, approach and lift heights, twist angle, push distance, wait
lengths and Gaussian action noise, all drawn from the `rng` given to `make_expert`.

Perturbed execution (`perturb` > 0, DART: Laskey et al., 2017): while moving, the expert *executes*
its action plus N(0, perturb) on the translation but reports the unperturbed action as `label`, so a
demonstration recorded with the labels visits states off the expert's own path together with the
expert's correction from there — what a cloned policy needs when its own small errors push it off.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from kisa_lerobot.sim.playtable import scene as S
from kisa_lerobot.sim.playtable.env import POS_SCALE, ROT_SCALE, PlaytableEnv, quat_to_euler
from kisa_lerobot.sim.playtable.state import BLOCKS, DRAWER, GRIPPER, SLIDER, SWITCH

OPEN, CLOSE = 1.0, -1.0
Z_SAFE = 0.19  # transit height of the tcp above the desk
PRESS_SPEED = 0.25  # cap on |action| while pressing the button (5 mm / step)
GRASP_CLEAR = 0.036  # tcp height above the supporting surface when grasping (pad bottoms 6 mm above it)
END_PUSH = 0.02  # how far past a joint's end stop the hand aims when it drives a knob to that stop
END_TOL = 0.002  # a driven joint within this of its end stop has arrived
Target = Callable[[PlaytableEnv], tuple[np.ndarray, float]]


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


@dataclass
class Phase:
    """Move the tcp to `target(env)` (position, yaw) with the gripper at `grip`, or wait `wait` steps."""

    target: Target | None
    grip: float
    tol: float = 0.006
    wait: int = 0
    track: bool = False
    max_steps: int = 60
    name: str = ""
    speed: float | None = None  # cap on |action| for this phase (None: the expert's own speed)
    action: np.ndarray | None = None  # for a wait phase: the fixed action to send (default: hold)
    until: Callable[[PlaytableEnv], bool] | None = None  # also ends the move when true (an end stop hit)


def tcp(env: PlaytableEnv) -> np.ndarray:
    return env.data.xpos[env.ids["hand"]].copy()


def hand_yaw(env: PlaytableEnv) -> float:
    return float(quat_to_euler(env.data.xquat[env.ids["hand"]])[2])


def block_pos(env: PlaytableEnv, color: str) -> np.ndarray:
    return env.data.xpos[env.ids[f"{color}_body"]].copy()


def block_yaw(env: PlaytableEnv, color: str) -> float:
    return float(quat_to_euler(env.data.xquat[env.ids[f"{color}_body"]])[2])


def grasp_yaw(env: PlaytableEnv, color: str, preferred: float) -> float:
    """The hand yaw nearest `preferred` that puts the pads on two opposite faces of the block."""
    if env.block_geoms[color].shape == "cylinder":
        return preferred
    d = (block_yaw(env, color) - preferred + np.pi / 4) % (np.pi / 2) - np.pi / 4
    return preferred + d


def near_mod_pi(yaw_now: float, goal: float) -> float:
    """`goal` or `goal + pi`, whichever is nearer the current yaw (the two pads are symmetric)."""
    d = (goal - yaw_now + np.pi / 2) % np.pi - np.pi / 2
    return yaw_now + d


class PreconditionError(RuntimeError):
    """The scene does not hold what the expert's plan starts from (a block alone on the table to
    stack on, a stack to take apart). The chain sampler reasons on symbolic places, while the physics
    of the tasks before may leave the blocks otherwise (one leaning on another, one knocked off), so a
    demo meeting this is redrawn like any other failed attempt."""


class Expert:
    """A scripted demonstrator for one task; call `act(env)` every step until `done`."""

    def __init__(self, task: str, rng: np.random.Generator, perturb: float = 0.0):
        self.task = task
        self.rng = rng
        self.perturb = float(perturb)
        self.label: np.ndarray | None = None  # the unperturbed action of the last `act`
        self.speed = float(rng.uniform(0.65, 1.0))
        self.rot_speed = float(rng.uniform(0.6, 1.0))
        self.noise = float(rng.uniform(0.0, 0.06))
        self.phases: list[Phase] | None = None
        self.done = False
        self._i = 0
        self._n = 0
        self._frozen: tuple[np.ndarray, float] | None = None
        self._grip = OPEN
        self.failed_phase: str | None = None

    # ---------------------------------------------------------------- control
    def act(self, env: PlaytableEnv) -> np.ndarray:
        env = env.unwrapped
        if self.phases is None:
            self._grip = OPEN if env.robot_obs()[7] >= 0 else CLOSE
            self.phases = self.plan(env)
        while self._i < len(self.phases):
            ph = self.phases[self._i]
            if ph.target is None:
                if self._n < ph.wait:
                    self._n += 1
                    self._grip = ph.grip
                    if ph.action is None:
                        return self._hold(env)
                    self.label = ph.action.copy()
                    return ph.action.copy()
            else:
                if self._frozen is None or ph.track:
                    self._frozen = ph.target(env)
                pos, yaw = self._frozen
                err = pos - tcp(env)
                yerr = _wrap(yaw - hand_yaw(env))
                reached = np.linalg.norm(err) < ph.tol and abs(yerr) < 0.06
                reached = reached or (ph.until is not None and ph.until(env))
                if not reached and self._n < ph.max_steps:
                    self._n += 1
                    self._grip = ph.grip
                    return self._move(env, err, yerr, ph.speed)
                if not reached:
                    self.failed_phase = self.failed_phase or ph.name
            self._i += 1
            self._n = 0
            self._frozen = None
        self.done = True
        return self._hold(env)

    def _move(self, env: PlaytableEnv, err: np.ndarray, yerr: float, cap: float | None = None) -> np.ndarray:
        a = np.zeros(7)
        p = err / POS_SCALE
        m = np.abs(p).max()
        speed = self.speed if cap is None else min(cap, self.speed)
        if m > speed:
            p *= speed / m
        a[:3] = p + self.rng.normal(0.0, self.noise, 3)
        rp = quat_to_euler(env.data.xquat[env.ids["hand"]])[:2]
        a[3:5] = np.clip(-rp / ROT_SCALE, -1, 1)
        a[5] = np.clip(yerr / ROT_SCALE, -self.rot_speed, self.rot_speed)
        a[6] = self._grip
        a = np.clip(a, -1.0, 1.0)
        self.label = a
        if self.perturb > 0:
            a = a.copy()
            a[:3] = np.clip(a[:3] + self.rng.normal(0.0, self.perturb, 3), -1.0, 1.0)
        return a

    def _hold(self, env: PlaytableEnv) -> np.ndarray:
        a = np.zeros(7)
        a[6] = self._grip
        self.label = a
        return a

    # ---------------------------------------------------------------- building blocks
    def _u(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def _move_to(self, pos, yaw, grip, tol=0.008, track=False, name="", max_steps=60) -> Phase:
        if callable(pos):
            fn = pos
        else:
            p = np.asarray(pos, dtype=np.float64)

            def fn(env, p=p, yaw=yaw):
                return p, yaw

        return Phase(fn, grip, tol=tol, track=track, name=name, max_steps=max_steps)

    def _wait(self, grip: float, n: int | None = None) -> Phase:
        return Phase(None, grip, wait=n if n is not None else int(self.rng.integers(5, 8)), name="wait")

    def _transit(self, env: PlaytableEnv, xy, yaw: float, grip: float, z: float = Z_SAFE) -> list[Phase]:
        """Leave the cabinet / drawer if inside, rise to `z`, then go over `xy` at `z`."""
        out = []
        p = tcp(env)
        # A hand still around the door knob (at transit height) must clear it before moving sideways.
        knob = S.DOOR_KNOB + np.array([env.scene_obs()[SLIDER], 0.0, 0.0])
        if np.linalg.norm(p - knob) < 0.08:
            z = max(z, knob[2] + 0.075)
        if p[1] > S.CABINET_FRONT_Y - 0.02 and p[2] < 0.42:
            out.append(
                self._move_to((p[0], 0.06, max(p[2], S.SHELF_Z + 0.05)), hand_yaw(env), grip, name="leave")
            )
        # Rise with the gripper as it is: closing it right away could grab a block the last task just
        # released between the pads, opening it would drop a held one.
        now = OPEN if env.robot_obs()[7] >= 0 else CLOSE
        out.append(
            self._move_to(
                lambda e: (np.array([*tcp(e)[:2], z]), hand_yaw(e)), None, now, tol=0.02, name="rise"
            )
        )
        out.append(self._move_to((xy[0], xy[1], z), yaw, grip, tol=0.015, name="transit"))
        return out

    def _grasp_top(self, env: PlaytableEnv, color: str, preferred_yaw: float | None = None) -> list[Phase]:
        """Top-down grasp of a block resting on something, then a short lift."""
        b = block_pos(env, color)
        h = env.block_geoms[color].half
        support = b[2] - h
        yaw = grasp_yaw(env, color, hand_yaw(env) if preferred_yaw is None else preferred_yaw)
        off = self.rng.uniform(-0.003, 0.003, 2)
        zg = support + GRASP_CLEAR + self._u(-0.002, 0.004)
        zpre = max(support + 2 * h + 0.05, Z_SAFE if support > 0.05 else Z_SAFE)
        out = self._transit(env, b[:2] + off, yaw, OPEN, z=zpre)

        def down(e, c=color, off=off, zg=zg, yaw=yaw):
            return np.array([*(block_pos(e, c)[:2] + off), zg]), yaw

        out.append(self._move_to(down, None, OPEN, tol=0.004, track=True, name="descend"))
        out.append(self._wait(CLOSE, int(self.rng.integers(6, 9))))
        return out

    def _grasp_shelf(self, env: PlaytableEnv, color: str) -> list[Phase]:
        """Grasp of a block on the cabinet shelf, reached from the front through the opening.

        The hand enters straight along +y with the pads across x (open, their inner faces 4.5 cm from
        the centre, clear of any block corner at 3.5 cm), then turns in place onto the block's faces:
        a diagonal entry would push the block into the back wall."""
        b = block_pos(env, color)
        yaw_in = near_mod_pi(hand_yaw(env), np.pi / 2)
        zg = S.SHELF_Z + GRASP_CLEAR + self._u(0.0, 0.004)
        off = self._u(-0.003, 0.003)
        pre = np.array([b[0] + off, 0.10])
        out = self._transit(env, pre, yaw_in, OPEN, z=Z_SAFE + 0.03)
        out.append(self._move_to((pre[0], pre[1], zg), yaw_in, OPEN, tol=0.005, name="lower"))

        def into(e, c=color, zg=zg, yaw=yaw_in, off=off):
            return np.array([block_pos(e, c)[0] + off, block_pos(e, c)[1], zg]), yaw

        def turn(e, c=color, zg=zg, yaw=yaw_in, off=off):
            return np.array([block_pos(e, c)[0] + off, block_pos(e, c)[1], zg]), grasp_yaw(e, c, yaw)

        out.append(self._move_to(into, None, OPEN, tol=0.004, track=True, name="enter"))
        out.append(self._move_to(turn, None, OPEN, tol=0.004, track=True, name="turn"))
        out.append(self._wait(CLOSE, int(self.rng.integers(6, 9))))
        return out

    def _lift(self, dz: float, grip: float = CLOSE) -> Phase:
        def up(e, dz=dz):
            p = tcp(e)
            return np.array([p[0], p[1], p[2] + dz]), hand_yaw(e)

        return self._move_to(up, None, grip, tol=0.008, name="lift")

    def _release_and_rise(self, dz: float = 0.08) -> list[Phase]:
        return [self._wait(OPEN, int(self.rng.integers(5, 8))), self._lift(dz, OPEN)]

    def _knob_grab(self, env: PlaytableEnv, knob_at, zpre: float, chase: bool = False) -> list[Phase]:
        """Go over a knob at height `zpre`, descend onto it and close. `knob_at(env)`: the knob's centre
        now, tracked during the descent; `chase`: first follow it at `zpre` too (a door left part-way
        is still running on to its detent's end when the plan is made)."""
        yaw = near_mod_pi(hand_yaw(env), np.pi / 2)
        out = self._transit(env, knob_at(env)[:2], yaw, OPEN, z=zpre)
        dz = np.array([0.0, 0.0, self._u(-0.003, 0.003)])
        if chase:
            out.append(
                self._move_to(
                    lambda e: (np.array([*knob_at(e)[:2], zpre]), yaw),
                    None,
                    OPEN,
                    tol=0.01,
                    track=True,
                    name="over",
                )
            )
        out.append(
            self._move_to(lambda e: (knob_at(e) + dz, yaw), None, OPEN, tol=0.004, track=True, name="knob")
        )
        out.append(self._wait(CLOSE, int(self.rng.integers(6, 9))))
        return out

    # ---------------------------------------------------------------- plans per task
    def plan(self, env: PlaytableEnv) -> list[Phase]:
        t = self.task
        if t.startswith(("rotate_", "push_")) and t != "push_into_drawer":
            color = t.split("_")[1]
            return (
                self._plan_rotate(env, color, t.endswith("left"))
                if t.startswith("rotate")
                else (self._plan_push(env, color, t.endswith("right")))
            )
        if t.startswith("move_slider"):
            return self._plan_slider(env, t.endswith("right"))
        if t in ("open_drawer", "close_drawer"):
            return self._plan_drawer(env, t == "open_drawer")
        if t.startswith("lift_"):
            _, color, _, source = t.split("_")
            return self._plan_lift(env, color, source)
        if t in ("place_in_slider", "place_in_drawer"):
            return self._plan_place(env, t.split("_")[-1])
        if t == "push_into_drawer":
            return self._plan_push_into_drawer(env)
        if t == "stack_block":
            return self._plan_stack(env)
        if t == "unstack_block":
            return self._plan_unstack(env)
        if t in ("turn_on_led", "turn_off_led"):
            return self._plan_button(env)
        if t in ("turn_on_lightbulb", "turn_off_lightbulb"):
            return self._plan_switch(env, t == "turn_on_lightbulb")
        raise KeyError(f"No expert for task {t!r}.")

    def _plan_rotate(self, env, color, left):
        """Grasp, lift 2-3 cm, twist by 83-100 deg, and let go in the air: the block drops 2-3 cm
        and lands flat, so the oracle reports the rotation only once the gripper no longer touches it
        (a next task on the same block then starts with the gripper off it, as lift's oracle needs)."""
        out = self._grasp_top(env, color)
        out.append(self._lift(self._u(0.022, 0.028)))
        sign = 1.0 if left else -1.0
        angle = sign * self._u(1.45, 1.75)

        def twist_target(e, angle=angle):
            return tcp(e), _wrap(hand_yaw(e) + angle)

        out.append(Phase(twist_target, CLOSE, tol=0.01, max_steps=80, name="twist"))
        out += self._release_and_rise(0.06)
        return out

    def _plan_push(self, env, color, right):
        b = block_pos(env, color)
        h = env.block_geoms[color].half
        s = 1.0 if right else -1.0
        yaw = hand_yaw(env)  # closed pads are a 2 x 2 cm square: any yaw pushes alike
        z = b[2] - h + GRASP_CLEAR - 0.004 + self._u(-0.002, 0.003)
        start_x = b[0] - s * (h + 0.035)
        dist = self._u(0.135, 0.16)
        # Stop short of a block lying in the lane when there is room for the 0.1 m push: ending in
        # contact with it would change the block's surfaces, which the oracle rejects (as CALVIN's).
        for k in BLOCKS:
            o = block_pos(env, k)
            ahead = s * (o[0] - b[0])
            if k != color and abs(o[1] - b[1]) < 0.07 and abs(o[2] - b[2]) < 0.02 and ahead > 0:
                room = ahead - h - env.block_geoms[k].half - 0.012
                if room > 0.112:
                    dist = min(dist, room)
        goal_x = b[0] + s * dist - s * (h + 0.012)
        out = self._transit(env, (start_x, b[1]), yaw, CLOSE)
        out.append(self._move_to((start_x, b[1], z), yaw, CLOSE, tol=0.005, name="lower"))

        # Push in contact to 7.8 cm, then one full-speed step (2 cm) and a stop: the block slides on
        # by itself (~4 mm at 0.3 m/s, friction 1) past the oracle's 10 cm, so the task is reported
        # with the pusher off the block, and a next task on it (lift's oracle needs the gripper off
        # it at the start) can succeed. If the slide falls short, the push resumes in contact.
        x0 = b[0]

        def near(e, c=color, z=z, yaw=yaw, x0=x0):
            bp, p = block_pos(e, c), tcp(e)
            return np.array([p[0] + (x0 + s * 0.082 - bp[0]), bp[1], z]), yaw

        out.append(self._move_to(near, None, CLOSE, tol=0.002, track=True, name="push", max_steps=50))
        flick = np.zeros(7)
        flick[0], flick[6] = s, CLOSE
        out.append(Phase(None, CLOSE, wait=1, name="flick", action=flick))
        out.append(Phase(None, CLOSE, wait=3, name="stop"))
        # Short of 10 cm: back off 1.2 cm and strike once more (the block is hit at full speed).
        out.append(
            self._move_to(
                lambda e: (tcp(e) - np.array([s * 0.012, 0, 0]), yaw), None, CLOSE, tol=0.003, name="back"
            )
        )
        out.append(Phase(None, CLOSE, wait=1, name="flick", action=flick))
        out.append(Phase(None, CLOSE, wait=3, name="stop"))

        def push(e, c=color, goal_x=goal_x, z=z, yaw=yaw):
            return np.array([goal_x, block_pos(e, c)[1], z]), yaw

        out.append(self._move_to(push, None, CLOSE, tol=0.006, track=True, name="push_on", max_steps=30))
        out.append(
            self._move_to(lambda e: (tcp(e) - np.array([s * 0.02, 0, 0]), yaw), None, CLOSE, name="back")
        )
        out.append(self._lift(0.08, CLOSE))
        return out

    def _plan_slider(self, env, right):
        axis = np.array([1.0, 0.0, 0.0])
        end = S.DOOR_RANGE if right else 0.0
        return self._plan_to_end_stop(
            env, SLIDER, S.DOOR_KNOB, axis, end, S.DOOR_KNOB[2] + 0.07, 0.07, "slide"
        )

    def _plan_drawer(self, env, open_):
        axis = np.array([0.0, -1.0, 0.0])  # the knob moves towards -y as the drawer opens
        end = S.DRAWER_RANGE if open_ else 0.0
        return self._plan_to_end_stop(env, DRAWER, S.DRAWER_KNOB, axis, end, Z_SAFE, 0.12, "pull")

    def _plan_to_end_stop(self, env, index, knob0, axis, end, zpre, rise, name) -> list[Phase]:
        """Grab the knob of joint `index` (its centre `knob0 + q * axis` at joint position q) and drive
        it to `end` of the joint's range: the hand aims END_PUSH past the stop and the drive ends when
        the joint arrives. Aiming at the stop itself, a hand that ends within its position tolerance
        leaves the joint short, and from a part-way start (where a chain's previous task left the joint
        when its oracle fired) the oracle's threshold lies millimetres from the stop; a full-speed
        drive into the stop is also what a cloned policy reproduces best. The grasp follows the joint."""
        out = self._knob_grab(env, lambda e: knob0 + float(e.scene_obs()[index]) * axis, zpre, chase=True)
        yaw = out[-2].target(env)[1]
        past = end + (END_PUSH if end > 0 else -END_PUSH)
        drive = self._move_to(knob0 + past * axis, yaw, CLOSE, name=name)
        drive.until = lambda e: abs(float(e.scene_obs()[index]) - end) < END_TOL
        out.append(drive)
        out += self._release_and_rise(rise)
        return out

    def _plan_button(self, env):
        x, y = S.BUTTON_POS
        yaw = hand_yaw(env)
        out = self._transit(env, (x, y), yaw, CLOSE, z=Z_SAFE)
        press_z = S.BUTTON_TOP + 0.03 - self._u(0.013, 0.016)
        # Descend fast to just above the cap, then press slowly: a full-speed press goes from untouched to
        # toggled in one step, so the demos never show a half-pressed button, and a cloned policy that
        # arrives a few millimetres short stalls there (docs/results.md, Playtable experts).
        out.append(self._move_to((x, y, S.BUTTON_TOP + 0.045), yaw, CLOSE, tol=0.006, name="above"))
        press = self._move_to((x, y, press_z), yaw, CLOSE, tol=0.003, name="press", max_steps=30)
        press.speed = PRESS_SPEED
        out.append(press)
        out.append(self._wait(CLOSE, 2))
        out.append(self._move_to((x, y, 0.12), yaw, CLOSE, tol=0.01, name="up"))
        return out

    def _plan_switch(self, env, on):
        q = float(env.scene_obs()[SWITCH])
        knob = S.SWITCH_KNOB + np.array([q, 0.0, 0.0])
        knob[2] = GRASP_CLEAR
        out = self._knob_grab(env, lambda e, knob=knob: knob, zpre=Z_SAFE)
        goal_q = S.SWITCH_RANGE - 0.002 if on else 0.002
        out.append(
            self._move_to(knob + np.array([goal_q - q, 0, 0]), out[-2].target(env)[1], CLOSE, name="slide")
        )
        out += self._release_and_rise(0.08)
        return out

    def _plan_lift(self, env, color, source):
        if source == "slider":
            out = self._grasp_shelf(env, color)
            out.append(self._lift(self._u(0.06, 0.08)))
        else:
            out = self._grasp_top(env, color, np.pi / 2 if source == "drawer" else None)
            out.append(self._lift(self._u(0.09, 0.12) if source == "table" else self._u(0.12, 0.15)))
        return out

    def _held(self, env) -> str | None:
        c = env.block_contacts()
        held = [k for k in BLOCKS if GRIPPER in c[k]]
        return held[0] if len(held) == 1 else None

    def _pick_for_place(self, env, exclude=()) -> tuple[str, list[Phase]]:
        """The held block, or else grasp and lift a free table block."""
        held = self._held(env)
        if held is not None:
            return held, []
        c = env.block_contacts()
        cands = [k for k in BLOCKS if c[k] - {GRIPPER} == {"table"} and k not in exclude]
        if not cands:
            raise PreconditionError(f"{self.task}: no block is held and none rests alone on the table.")
        color = cands[int(self.rng.integers(len(cands)))]
        out = self._grasp_top(env, color)
        out.append(self._lift(0.1))
        return color, out

    def _held_offset(self, env, color) -> float:
        """tcp height above the held block's bottom (measured; from the grasp height before lifting)."""
        return GRASP_CLEAR

    def _plan_place(self, env, dest):
        color, out = self._pick_for_place(env)
        h = env.block_geoms[color].half
        if dest == "slider":
            door = float(env.scene_obs()[SLIDER])
            x, y = self._shelf_spot(env, color, right=door < S.DOOR_RANGE / 2)
            zc = S.SHELF_Z + GRASP_CLEAR + 0.02 + (h - S.BLOCK_HALF)
            yaw_fn = lambda e: near_mod_pi(hand_yaw(e), np.pi / 2)  # noqa: E731
            out.append(self._lift_to(zc + 0.012))
            out.append(
                self._move_to(
                    lambda e: (np.array([x, 0.07, zc + 0.012]), yaw_fn(e)),
                    None,
                    CLOSE,
                    tol=0.01,
                    name="front",
                )
            )
            out.append(
                self._move_to(
                    lambda e: (np.array([x, y, zc + 0.012]), hand_yaw(e)),
                    None,
                    CLOSE,
                    tol=0.006,
                    name="insert",
                )
            )
            out.append(
                self._move_to(
                    lambda e: (np.array([x, y, zc - 0.004]), hand_yaw(e)),
                    None,
                    CLOSE,
                    tol=0.005,
                    name="lower",
                )
            )
            out.append(self._wait(OPEN, int(self.rng.integers(6, 9))))
            out.append(
                self._move_to(
                    lambda e: (np.array([x, 0.07, zc]), hand_yaw(e)), None, OPEN, tol=0.01, name="out"
                )
            )
            return out
        q = float(env.scene_obs()[DRAWER])
        x = self._u(-0.1, 0.1)
        y = -0.2 - q / 2 + self._u(-0.015, 0.015)
        zc = 0.10
        yaw_fn = lambda e: near_mod_pi(hand_yaw(e), np.pi / 2)  # noqa: E731
        out.append(
            self._move_to(lambda e: (np.array([x, y, zc]), yaw_fn(e)), None, CLOSE, tol=0.01, name="over")
        )
        out.append(
            self._move_to(
                (x, y, S.DRAWER_FLOOR_Z + GRASP_CLEAR + 0.012), None, CLOSE, tol=0.006, name="lower"
            )
        )
        out[-1].target = lambda e, x=x, y=y: (
            np.array([x, y, S.DRAWER_FLOOR_Z + GRASP_CLEAR + 0.012]),
            hand_yaw(e),
        )
        out += self._release_and_rise(0.15)
        return out

    def _shelf_spot(self, env, color, right: bool) -> tuple[float, float]:
        """A free spot in the open cabinet half, as far as possible from blocks already there."""
        others = [block_pos(env, k)[:2] for k in BLOCKS if k != color and block_pos(env, k)[2] > S.SHELF_Z]
        xs = np.linspace(0.05, 0.25, 11) * (1 if right else -1)
        best, best_d = (float(xs[5]), 0.255), -1.0
        for x in xs:
            for y in (0.245, 0.265):
                d = min((np.linalg.norm(np.array([x, y]) - o) for o in others), default=1.0)
                d = min(d, 0.12) + self._u(0, 0.01)
                if d > best_d:
                    best, best_d = (float(x), y), d
        return best

    def _lift_to(self, z: float) -> Phase:
        return self._move_to(
            lambda e, z=z: (np.array([*tcp(e)[:2], z]), hand_yaw(e)), None, CLOSE, tol=0.01, name="lift_to"
        )

    def _plan_stack(self, env):
        color, out = self._pick_for_place(env)
        c = env.block_contacts()
        others = [k for k in BLOCKS if k != color and c[k] - {GRIPPER} == {"table"}]
        if not others:
            raise PreconditionError("stack_block: no block rests alone on the table to stack on.")
        base = others[int(self.rng.integers(len(others)))]
        hb = env.block_geoms[base].half
        zr = 2 * hb + GRASP_CLEAR + 0.008

        def over(e, base=base):
            return np.array([*block_pos(e, base)[:2], max(zr + 0.05, 0.13)]), hand_yaw(e)

        def down(e, base=base):
            return np.array([*block_pos(e, base)[:2], block_pos(e, base)[2] - hb + zr]), hand_yaw(e)

        out.append(self._lift_to(max(zr + 0.05, 0.13)))
        out.append(self._move_to(over, None, CLOSE, tol=0.008, track=True, name="over"))
        out.append(self._move_to(down, None, CLOSE, tol=0.005, track=True, name="lower"))
        out += self._release_and_rise(0.08)
        return out

    def _stacked_pair(self, env) -> tuple[str, str]:
        """(top, bottom) of a stack, found geometrically (contacts flicker while a block settles)."""
        for top in BLOCKS:
            for bot in BLOCKS:
                if top == bot:
                    continue
                pt, pb = block_pos(env, top), block_pos(env, bot)
                dz = pt[2] - pb[2]
                if np.hypot(*(pt[:2] - pb[:2])) < 0.045 and 0.03 < dz < 0.075:
                    return top, bot
        raise PreconditionError("unstack_block: no block rests on another block.")

    def _plan_unstack(self, env):
        """Grasp the top block, slide it until its centre is just inside the bottom block's edge, let
        go and rise, then nudge it over the edge with the closed pads from behind its upper half: it
        tips off onto the table by gravity, away from the pads. Contact with the bottom block thus
        ends while the hand is free and off the block (sliding it off while held would end that
        contact in the air, with the block still in the hand), as the symbolic effect (both blocks
        on the table, hand free) says."""
        top, bot = self._stacked_pair(env)
        out = self._grasp_top(env, top)
        pb = block_pos(env, bot)
        others = [block_pos(env, k)[:2] for k in BLOCKS if k not in (top, bot)]
        hb, ht = env.block_geoms[bot].half, env.block_geoms[top].half
        state: dict[str, np.ndarray] = {}

        def direction(e):
            if "u" not in state:  # along the hand's approach axis (across the pads), towards free space
                y = grasp_yaw(e, top, hand_yaw(e))
                u = np.array([np.cos(y), np.sin(y)])
                best, score = u, -np.inf
                for cand in (u, -u):
                    spot = pb[:2] + cand * 0.08
                    sc = min((np.linalg.norm(spot - o) for o in others), default=1.0) - 0.5 * np.linalg.norm(
                        spot
                    )
                    if sc > score:
                        best, score = cand, sc
                state["u"] = best
            return state["u"]

        def slide(e):
            return np.array([*(pb[:2] + direction(e) * (hb - 0.006)), tcp(e)[2] - 0.002]), hand_yaw(e)

        def behind_high(e):
            bt = block_pos(e, top)
            return np.array([*(bt[:2] - direction(e) * (ht + 0.022)), bt[2] + 0.06]), hand_yaw(e)

        def behind(e):
            bt = block_pos(e, top)
            return np.array([*(bt[:2] - direction(e) * (ht + 0.022)), bt[2] + 0.012]), hand_yaw(e)

        def nudge(e):
            p = tcp(e)
            return np.array([*(p[:2] + direction(e) * 0.065), p[2]]), hand_yaw(e)

        # Slowly, pressing lightly: friction 1 between the blocks could tip the bottom one too.
        out.append(Phase(slide, CLOSE, tol=0.004, max_steps=40, name="slide", speed=0.35))
        out.append(self._wait(OPEN, 4))
        out.append(self._lift(0.05, OPEN))
        out.append(Phase(behind_high, CLOSE, tol=0.008, max_steps=40, name="behind_high"))
        out.append(Phase(behind, CLOSE, tol=0.005, max_steps=30, name="behind"))
        out.append(Phase(nudge, CLOSE, tol=0.006, max_steps=25, name="nudge", speed=0.4))
        out.append(self._lift(0.08, CLOSE))
        return out

    def _plan_push_into_drawer(self, env):
        """Push the front-most free table block off the desk's front edge into the open drawer; a block
        beside the drawer's width (|x| > 0.16, e.g. after a sideways push) is first pushed towards the
        middle. Targets are taken when each phase starts, from where the block is then."""
        c = env.block_contacts()
        cands = [k for k in BLOCKS if c[k] - {GRIPPER} == {"table"}]
        if not cands:
            raise PreconditionError("push_into_drawer: no block rests alone on the table.")
        inside = [k for k in cands if abs(block_pos(env, k)[0]) < 0.16] or cands
        color = min(inside, key=lambda k: block_pos(env, k)[1])
        b = block_pos(env, color)
        h = env.block_geoms[color].half
        yaw = hand_yaw(env)  # closed pads are a 2 x 2 cm square: any yaw pushes alike
        z = b[2] - h + GRASP_CLEAR - 0.004
        out: list[Phase] = []
        if abs(b[0]) > 0.16:
            s = np.sign(b[0])
            side_x = b[0] + s * (h + 0.035)
            out += self._transit(env, (side_x, b[1]), yaw, CLOSE)
            out.append(self._move_to((side_x, b[1], z), yaw, CLOSE, tol=0.005, name="lower_side"))
            goal_x = s * self._u(0.06, 0.1) + s * (h + 0.012)

            def side(e, c=color, goal_x=goal_x):
                return np.array([goal_x, block_pos(e, c)[1], z]), yaw

            out.append(self._move_to(side, None, CLOSE, tol=0.006, track=True, name="center", max_steps=40))
            out.append(self._lift(0.06, CLOSE))
        goal_y = S.DESK_FRONT_Y - self._u(0.06, 0.08) + h + 0.012

        def above(e, c=color):
            bp = block_pos(e, c)
            return np.array([bp[0], bp[1] + h + 0.035, max(Z_SAFE, tcp(e)[2])]), yaw

        def behind(e, c=color):
            bp = block_pos(e, c)
            return np.array([bp[0], bp[1] + h + 0.035, z]), yaw

        def push(e, c=color):
            return np.array([block_pos(e, c)[0], goal_y, z]), yaw

        if not out:
            out += self._transit(env, (b[0], b[1] + h + 0.035), yaw, CLOSE)
        else:
            out.append(self._move_to(above, None, CLOSE, tol=0.015, name="above"))
        out.append(self._move_to(behind, None, CLOSE, tol=0.005, name="lower"))
        out.append(self._move_to(push, None, CLOSE, tol=0.008, track=False, name="push", max_steps=50))
        out.append(self._lift(0.12, CLOSE))
        return out


def make_expert(task_name: str, rng: np.random.Generator, perturb: float = 0.0) -> Expert:
    from kisa_lerobot.sim.playtable.tasks import get_task

    get_task(task_name)  # a clear KeyError for unknown tasks
    return Expert(task_name, rng, perturb)


def run_expert(
    env: PlaytableEnv,
    task: str,
    rng: np.random.Generator,
    max_steps: int = 180,
    on_step: Callable[[np.ndarray, dict], None] | None = None,
    extra_steps: int = 3,
    perturb: float = 0.0,
) -> tuple[bool, int]:
    """Run the expert of `task` on the env from its current state until the env reports the task done
    (the env must have been reset with `tasks` containing it as the current subtask) or the expert
    finished plus `extra_steps`, or `max_steps`. Returns (subtask succeeded, steps taken)."""
    expert = make_expert(task, rng, perturb)
    base = env.unwrapped
    start_index = base.subtask_index
    after = 0
    for n in range(1, max_steps + 1):
        action = expert.act(base)
        obs, _, _, _, info = env.step(action)
        if on_step is not None:
            on_step(action, info)
        if info["subtask_index"] > start_index:
            return True, n
        if expert.done:
            after += 1
            if after > extra_steps:
                break
    return False, n


def benchmark_experts(
    trials: int = 50,
    seed: int = 0,
    categories: list[str] | None = None,
    variation=None,
    progress: bool = True,
    embodiment: str = "hand",
) -> dict[str, dict[str, float]]:
    """Expert success per CALVIN category over `trials` seeded trials each:
    {category: {"success", "trials", "mean_steps", "max_steps"}} (steps of the measured task).

    Each trial draws a task of the category and a start state from which it is possible
    (`sample_trial`), runs the prerequisite experts (e.g. lift before place), then the measured
    expert, judged by the oracle through the env's task tracking. A trial whose prerequisite fails
    counts as a failure. `variation` (a SceneVariation or level name) and `embodiment` pick the
    scene (PlaytableEnv's options)."""
    from kisa_lerobot.sim.playtable.tasks import CATEGORIES

    env = PlaytableEnv(render=False, variation=variation, embodiment=embodiment)
    rng = np.random.default_rng(seed)
    out = {}
    for cat in categories or list(CATEGORIES):
        ok, steps = 0, []
        for _ in tqdm(range(trials), desc=f"expert {cat}", disable=not progress, leave=False):
            state, prereq, task = sample_trial(cat, rng)
            env.reset(
                seed=int(rng.integers(2**31)), options={"initial_state": state, "tasks": prereq + [task]}
            )
            good = all(run_expert(env, t, rng)[0] for t in prereq)
            if good:
                good, n = run_expert(env, task, rng)
                steps.append(n)
            ok += int(good)
        out[cat] = {
            "success": ok,
            "trials": trials,
            "mean_steps": float(np.mean(steps)) if steps else float("nan"),
            "max_steps": int(max(steps)) if steps else 0,
        }
    env.close()
    return out


def sample_trial(category: str, rng: np.random.Generator):
    """(start state, prerequisite tasks, measured task) for one trial of `category`."""
    from kisa_lerobot.sim.playtable.initial_states import INITIAL_STATES
    from kisa_lerobot.sim.playtable.tasks import TASKS

    def pick(seq):
        return seq[int(rng.integers(len(seq)))]

    names = [t for t, v in TASKS.items() if v.category == category]
    for _ in range(1000):
        s = pick(INITIAL_STATES)
        task = pick(names)
        table = [c for c in BLOCKS if s.block_place(c) == "table"]
        open_half = "slider_right" if s.slider == "left" else "slider_left"
        if category in ("rotate_push_block", "lift_table"):
            color = task.split("_")[1]
            if s.block_place(color) == "table":
                return s, [], task
        elif category == "lift_slider":
            color = task.split("_")[1]
            if s.block_place(color) == open_half:
                return s, [], task
        elif category == "slider":
            if (task == "move_slider_right") == (s.slider == "left"):
                return s, [], task
        elif category == "drawer":
            if (task == "open_drawer") == (s.drawer == "closed"):
                return s, [], task
        elif category == "lights":
            flags = {
                "turn_on_led": not s.led,
                "turn_off_led": s.led,
                "turn_on_lightbulb": not s.lightbulb,
                "turn_off_lightbulb": s.lightbulb,
            }
            if flags[task]:
                return s, [], task
        elif category == "lift_drawer":
            if s.drawer == "open" and table:
                color = task.split("_")[1]
                if s.block_place(color) == "table":
                    return s, [f"lift_{color}_block_table", "place_in_drawer"], task
        elif category == "place":
            if table and (task == "place_in_slider" or s.drawer == "open"):
                return s, [f"lift_{pick(table)}_block_table"], task
        elif category == "push_into_drawer":
            if s.drawer == "open" and table:
                return s, [], task
        elif category == "stack":
            if len(table) == 2:
                return s, [f"lift_{table[0]}_block_table"], task
        elif category == "unstack":
            if len(table) == 2:
                return s, [f"lift_{table[0]}_block_table", "stack_block"], task
    raise RuntimeError(f"No start state found for category {category!r}.")
