"""The scripted experts on real physics, judged by the task oracle: every CALVIN category succeeds
from valid start states, and an expert does its task and no other."""

from __future__ import annotations

import numpy as np
import pytest

from kisa_lerobot.sim.playtable.experts import make_expert, run_expert, sample_trial
from kisa_lerobot.sim.playtable.initial_states import INITIAL_STATES
from kisa_lerobot.sim.playtable.tasks import CATEGORIES, TASKS, completed_tasks


def _trial(env, category, seed):
    rng = np.random.default_rng(seed)
    state, prereq, task = sample_trial(category, rng)
    env.reset(seed=seed, options={"initial_state": state, "tasks": prereq + [task]})
    for t in prereq:
        ok, _ = run_expert(env, t, rng)
        assert ok, f"prerequisite {t} of {task} failed (seed {seed})"
    start = env.scene_info()
    ok, steps = run_expert(env, task, rng)
    return task, ok, steps, completed_tasks(start, env.scene_info())


@pytest.mark.parametrize("category", CATEGORIES)
def test_expert_category_succeeds(physics_env, category):
    for seed in (0, 1):
        task, ok, steps, done = _trial(physics_env, category, 1000 * CATEGORIES.index(category) + seed)
        assert ok, f"expert {task} failed (seed {seed})"
        assert steps <= 180, f"{task} took {steps} steps, over CALVIN's 360-step budget at 30 Hz"
        assert done == [task], f"{task} also did {done}"


def test_expert_demos_differ_between_seeds(physics_env):
    from kisa_lerobot.sim.playtable.state import SymbolicState

    st = SymbolicState(red_block="table", blue_block="table", pink_block="slider_left")
    traces = []
    for seed in (0, 1):
        physics_env.reset(seed=5, options={"initial_state": st, "tasks": ["lift_red_block_table"]})
        acts: list[np.ndarray] = []
        run_expert(
            physics_env,
            "lift_red_block_table",
            np.random.default_rng(seed),
            on_step=lambda a, i, acts=acts: acts.append(a),
        )
        traces.append(np.array(acts))
    n = min(len(t) for t in traces)
    assert not np.allclose(traces[0][:n], traces[1][:n])


def test_make_expert_rejects_unknown_task(rng):
    with pytest.raises(KeyError, match="open_the_drawer"):
        make_expert("open_the_drawer", rng)
    assert len(TASKS) == 34


def test_experts_chain_through_sampled_chains(physics_env):
    """Experts started wherever the previous one was cut off (the step the oracle fired), through
    CALVIN-style chains of 5: the average completed length must stay near 5 (measured 4.8 over 40
    chains; see benchmarks/bench_playtable.py)."""
    from kisa_lerobot.sim.playtable.chains import sample_chains

    rng = np.random.default_rng(0)
    lengths = []
    for i, (state, chain) in enumerate(sample_chains(6, seed=0)):
        physics_env.reset(seed=i, options={"initial_state": state, "tasks": chain})
        done = 0
        for task in chain:
            if not run_expert(physics_env, task, rng)[0]:
                break
            done += 1
        lengths.append(done)
    assert np.mean(lengths) >= 4.0, lengths


@pytest.mark.parametrize(
    "pair",
    [("open_drawer", "close_drawer"), ("move_slider_right", "move_slider_left")],
    ids=["drawer", "door"],
)
def test_joint_experts_succeed_from_where_the_last_oracle_fired(physics_env, pair):
    """A drawer / door task after its opposite (as the articulated task set's chains allow) starts
    part-way, where the oracle stopped the last one: the next oracle's threshold then lies millimetres
    from the joint's end stop, so the expert must drive the joint all the way to the stop."""
    from kisa_lerobot.sim.playtable.state import DRAWER, SLIDER, SymbolicState
    from kisa_lerobot.study.diagnostics import joint_start

    index, lo = (DRAWER, "closed") if pair[0] == "open_drawer" else (SLIDER, "left")
    rng = np.random.default_rng(3)
    starts = []
    for seed in (0, 1):
        state = SymbolicState(**{("drawer" if index == DRAWER else "slider"): lo})
        chain = [pair[k % 2] for k in range(4)]
        physics_env.reset(seed=seed, options={"initial_state": state, "tasks": chain})
        for k, task in enumerate(chain):
            scene = physics_env.unwrapped.scene_obs().copy()
            starts.append(joint_start(task, scene))
            ok, _ = run_expert(physics_env, task, rng)
            assert ok, f"{task} (attempt {k}, seed {seed}) failed from joint position {scene[index]:.3f}"
    assert "part-way" in starts, starts


def test_perturbed_experts_label_clean_actions_and_still_succeed(physics_env):
    """DART-style execution on the articulated tasks: the executed move differs from the reported
    label (the unperturbed action), waits are not perturbed, and every task still completes."""
    from kisa_lerobot.sim.playtable.chains import is_possible
    from kisa_lerobot.sim.playtable.initial_states import INITIAL_STATES
    from kisa_lerobot.sim.playtable.tasks import task_set

    rng = np.random.default_rng(3)
    smallest = []
    for k, task in enumerate(task_set("articulated")):
        state = [s for s in INITIAL_STATES if is_possible(s, task)][k]
        physics_env.reset(seed=k, options={"initial_state": state, "tasks": [task]})
        expert = make_expert(task, rng, perturb=0.3)
        diffs, done = [], False
        for _ in range(180):
            action = expert.act(physics_env.unwrapped)
            diffs.append(np.abs(action - expert.label)[:3].max())
            assert np.array_equal(action[3:], expert.label[3:])  # rotation and gripper untouched
            if physics_env.step(action)[4]["subtask_index"] > 0:
                done = True
                break
        assert done, task
        assert np.mean(np.array(diffs) > 0) > 0.5, task  # most steps are perturbed moves
        smallest.append(min(diffs))
    assert min(smallest) == 0.0  # ... but not the waits (gripper closing on the drawer handle)


def test_unperturbed_expert_labels_are_its_actions(physics_env, rng):
    state = INITIAL_STATES[0]
    physics_env.reset(
        seed=0,
        options={"initial_state": state, "tasks": ["turn_on_led" if not state.led else "turn_off_led"]},
    )
    expert = make_expert("turn_on_led" if not state.led else "turn_off_led", rng)
    for _ in range(20):
        action = expert.act(physics_env.unwrapped)
        assert np.array_equal(action, expert.label)
        physics_env.step(action)


@pytest.mark.parametrize("led", [False, True])
def test_button_expert_demonstrates_a_half_pressed_button(physics_env, led):
    """The demos must show the button part-way down for several steps with the expert still pressing:
    a policy cloned from a full-speed press (untouched to toggled in about one step) stalls when it
    arrives a few millimetres short."""
    from kisa_lerobot.sim.playtable.scene import BUTTON_ON_DEPTH
    from kisa_lerobot.sim.playtable.state import BUTTON, SymbolicState

    task = "turn_off_led" if led else "turn_on_led"
    physics_env.reset(seed=3, options={"initial_state": SymbolicState(led=led), "tasks": [task]})
    seen: list[tuple[float, float]] = []  # (button depth before the action, commanded dz)
    depth = [float(physics_env.scene_obs()[BUTTON])]

    def record(action, info):
        seen.append((depth[-1], float(action[2])))
        depth.append(float(physics_env.scene_obs()[BUTTON]))

    ok, _ = run_expert(physics_env, task, np.random.default_rng(0), on_step=record)
    assert ok, f"{task} failed"
    half = [dz for d, dz in seen if 0.002 < d < BUTTON_ON_DEPTH]
    assert len(half) >= 2, (
        f"the button was part-way down for {len(half)} step(s): {np.round(depth, 4).tolist()}"
    )
    assert all(dz < 0 for dz in half), "the expert stopped pushing on a half-pressed button"


def test_dart_records_the_experts_correction_from_the_perturbed_state(physics_env):
    """With --perturb_actions the env executes the expert's move plus noise, and what the demos record
    (``expert.label``) is the expert's own move from the state that noise led to: it points from the
    current hand position to the phase's target, and the executed action is the label plus noise on
    the translation only."""
    from kisa_lerobot.sim.playtable.env import POS_SCALE
    from kisa_lerobot.sim.playtable.experts import tcp
    from kisa_lerobot.sim.playtable.state import SymbolicState

    physics_env.reset(seed=3, options={"initial_state": SymbolicState(), "tasks": ["open_drawer"]})
    expert = make_expert("open_drawer", np.random.default_rng(0), perturb=0.3)
    expert.noise = 0.0  # the expert's own jitter off: its label is then a function of the state alone
    moves = corrections = 0
    for _ in range(120):
        before = tcp(physics_env)
        action = expert.act(physics_env)
        label = expert.label
        if expert.done:
            break
        if expert._frozen is not None and np.abs(label[:3]).max() > 0.05:  # a move toward a target
            moves += 1
            towards = (expert._frozen[0] - before) / POS_SCALE
            cos = towards @ label[:3] / (np.linalg.norm(towards) * np.linalg.norm(label[:3]))
            assert cos > 0.999  # straight at the target from where the hand is now
            assert np.allclose(action[3:], label[3:]) and not np.allclose(action[:3], label[:3])
            corrections += int(np.linalg.norm(action[:3] - label[:3]) > 0.1)
        physics_env.step(action)
    assert moves > 20 and corrections > 10


def test_drawer_experts_succeed_from_a_partway_start(physics_env):
    """A drawer reset part-way (where a policy's drawer task leaves it: its oracle fires there) is
    where the reset puts it, and the drawer experts finish their task from it; a position with less
    than the oracle's threshold ahead is refused by name."""
    from kisa_lerobot.sim.playtable.env import partway_drawer_range
    from kisa_lerobot.sim.playtable.state import DRAWER, SymbolicState

    rng = np.random.default_rng(5)
    for seed, (drawer, chain) in enumerate((("closed", ["open_drawer"]), ("open", ["close_drawer"]))):
        state = SymbolicState(drawer=drawer, blue_block="drawer" if drawer == "open" else "table")
        lo, hi = partway_drawer_range(state)
        for q in (lo + 0.2 * (hi - lo), hi - 0.1 * (hi - lo)):
            physics_env.reset(
                seed=seed, options={"initial_state": state, "tasks": chain, "drawer_position": q}
            )
            assert physics_env.scene_obs()[DRAWER] == pytest.approx(q, abs=2e-3)
            ok, _ = run_expert(physics_env, chain[0], rng)
            assert ok, f"{chain[0]} failed from a {drawer} drawer at {q:.3f} m"
        with pytest.raises(ValueError, match="drawer_position"):
            physics_env.reset(options={"initial_state": state, "drawer_position": hi + 0.01})
