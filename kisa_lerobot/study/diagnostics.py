"""Where a trained policy loses its chains, one level at a time (issue 31's diagnostics).

- ``oracle_skill_success``: LISA's low level alone. Every task from many start states (one-task
  episodes under CALVIN's step budget), the high level bypassed: each decision is the oracle's skill
  of the task being done, so the instruction is never read. Per task and per CALVIN category.
- ``high_level_accuracy``: LISA's skill predictor alone, on the policy demos' own states (teacher
  forced, no closed loop): its choice at every decision frame (every H frames from the chain's start
  in chain mode, from each subtask's start in subtask mode, as at rollout) against the oracle's skill,
  instructed with the demos' own phrasings ("train") and with the held-out evaluation ones ("eval").
- ``conditional_success``: from a chain evaluation, success at subtask k given success at k - 1.
- ``oracle_skill_chains``: LISA's low level inside the study's chains (subtask mode, the oracle's
  skill at every decision), so the states a chain leaves behind are the low level's start states; the
  drawer and sliding-door tasks split by where their joint starts (an end of its range, or part-way:
  a previous subtask of the chain stopped as soon as the oracle saw it done).

Figures are written by ``recipes/diagnose_policies.py``.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from kisa_lerobot.sim.playtable.scene import DOOR_RANGE, DRAWER_RANGE
from kisa_lerobot.sim.playtable.state import DRAWER, SLIDER
from kisa_lerobot.sim.playtable.tasks import DRAWER_DELTA, SLIDER_DELTA, TASKS


def conditional_success(result_doc: dict) -> list[float]:
    """P(subtask k done | subtask k - 1 done) for k = 1..chain length, from an EvalResult document
    (NaN where no chain got that far)."""
    done = np.array([c["subtasks_done"] for c in result_doc["chains"]])
    length = len(result_doc["success_at"])
    out = []
    for k in range(1, length + 1):
        reached = done >= k - 1
        out.append(float(np.mean(done[reached] >= k)) if reached.any() else float("nan"))
    return out


def oracle_skills(policy, instructions: Sequence[str]) -> torch.Tensor:
    """The skill index (in the checkpoint's library) of each instruction's task: the oracle's choice
    for a one-task episode, whose instruction names its task in any of its phrasings."""
    names = list(policy.config.skill_names or [])
    lookup = {}
    for task in TASKS.values():
        if task.skill in names:
            for phrase in (*task.instructions, *task.eval_instructions):
                lookup[phrase] = names.index(task.skill)
    missing = sorted({t for t in instructions if t not in lookup})
    if missing:
        raise ValueError(
            f"No library skill for the instruction(s) {missing[:3]}: a one-task episode's instruction."
        )
    return torch.tensor([lookup[t] for t in instructions], dtype=torch.long)


def decide_oracle_skills(policy) -> None:
    """Bypass ``policy``'s high level: every decision is the oracle's skill of the instruction's task."""
    policy.choose_skills = lambda instructions, states, valid, previous=None: oracle_skills(
        policy, instructions
    ).to(states.device)


def scene_state_bound(chains: Sequence) -> float:
    """The average length a chain-mode high level that reads only the scene's symbolic state (and the
    chain's instruction) could reach on ``chains`` with a perfect low level: a chain stops at the first
    subtask whose start state it already met, in the same chain, before another subtask (the same input
    asking for two choices). What history beyond the scene could add at most."""
    from kisa_lerobot.sim.playtable.chains import apply_task

    lengths = []
    for state, tasks in chains:
        seen: dict = {}
        done = len(tasks)
        for k, task in enumerate(tasks):
            if seen.setdefault(state, task) != task:
                done = k
                break
            state = apply_task(state, task)
        lengths.append(done)
    return float(np.mean(lengths))


def one_task_episodes(task: str, n: int, seed: int) -> list:
    """``n`` one-task chains ``(start state, [task])``, start states drawn uniformly among CALVIN's 192
    where the task is possible; none for a task no start state allows (a block held or stacked, as
    place_in_drawer and unstack_block need, only ever follows another task)."""
    from kisa_lerobot.sim.playtable.chains import is_possible
    from kisa_lerobot.sim.playtable.initial_states import INITIAL_STATES

    states = [s for s in INITIAL_STATES if is_possible(s, task)]
    if not states:
        return []
    rng = np.random.default_rng(seed)
    return [(states[int(i)], [task]) for i in rng.integers(len(states), size=n)]


def _annotated_lisa(checkpoint: str | Path):
    """The checkpoint's batched rollout adapter; ValueError unless it is a LISA trained on annotations,
    the only policy whose skills name the tasks the oracle knows."""
    from kisa_lerobot.study.rollout import CheckpointChainPolicy

    adapter = CheckpointChainPolicy(checkpoint)
    if getattr(adapter.policy.config, "skill_source", None) != "annotations":
        raise ValueError(
            f"{checkpoint} is not a LISA trained on annotations: only its skills name tasks the oracle knows."
        )
    return adapter


def oracle_skill_success(
    checkpoint: str | Path,
    tasks: Sequence[str],
    episodes_per_task: int = 20,
    seed: int = 0,
    num_envs: int = 2,
    progress: bool = True,
) -> dict[str, dict]:
    """{task: {"attempts", "successes", "rate", "category"}} for a LISA checkpoint trained on
    annotations, each task run ``episodes_per_task`` times from start states where it is possible;
    a task no CALVIN start state allows is left out (it is measured only inside chains)."""
    from kisa_lerobot.sim.playtable.evaluation import evaluate
    from kisa_lerobot.study.rollout import make_rollout_env

    adapter = _annotated_lisa(checkpoint)
    decide_oracle_skills(adapter.policy)
    vec = make_rollout_env(num_envs, 1, "subtask")
    out = {}
    try:
        for i, task in enumerate(tasks):
            chains = one_task_episodes(task, episodes_per_task, seed + 7919 * i)
            if not chains:
                continue
            res = evaluate(adapter, vec, chains, seed=seed + 100_000 * i, progress=progress)
            n, k = res.task_attempts[task], res.task_successes[task]
            out[task] = {
                "attempts": n,
                "successes": k,
                "rate": k / n if n else 0.0,
                "category": TASKS[task].category,
            }
    finally:
        vec.close()
    return out


def _decision_frames(length: int, starts: Sequence[int], horizon: int) -> list[tuple[int, int]]:
    """(frame, start of its history) of every decision: every ``horizon`` frames from each start."""
    bounds = [*starts, length]
    return [(f, s) for s, e in zip(bounds[:-1], bounds[1:], strict=True) for f in range(s, e, horizon)]


def demo_decisions(
    policy,
    preprocessor,
    dataset_root: str | Path,
    episodes_file: str | Path,
    max_episodes: int = 200,
    phrasings: Sequence[str] = ("train", "eval"),
):
    """The skill predictor's inputs at every decision frame of the demos, as at rollout, with the
    oracle's skill there: yields ``(mode, phrasing, tasks, windows [N, T, S], valid [N, T], skills [N],
    previous [N])`` per episode (``previous``: the oracle's skill at the decision before in the same
    history, ``num_skills`` where there is none, what a ``skill_memory`` predictor reads), for mode in (chain, subtask) and each of ``phrasings``. Decisions fall every H
    frames from the chain's start in chain mode, from each subtask's start in subtask mode (whose
    window starts there too). ``dataset_root``: the demos' ground-truth policy data (states and skill
    columns); ``episodes_file``: the demos' ``meta/playtable_episodes.json`` (each episode's tasks and
    its own phrasings)."""
    import pyarrow.parquet as pq

    from kisa_lerobot.data import open_dataset, read_annotations
    from kisa_lerobot.sim.playtable.chains import join_instructions

    cfg = policy.config
    truth = read_annotations(open_dataset(root=dataset_root))
    episodes = json.loads(Path(episodes_file).read_text(encoding="utf-8"))[:max_episodes]
    keys = [k for k in ("observation.state", "observation.environment_state") if k in cfg.input_features]
    tables = [
        pq.read_table(p, columns=["episode_index", *keys])
        for p in sorted((Path(dataset_root) / "data").rglob("*.parquet"))
    ]
    t = cfg.context_length
    for ep in episodes:
        e = int(ep["episode_index"])
        rows = [tb.filter(np.asarray(tb.column("episode_index").to_numpy() == e)) for tb in tables]
        raw = {
            k: np.concatenate([np.stack(r.column(k).to_pylist()) for r in rows if r.num_rows]) for k in keys
        }
        with torch.no_grad():
            normed = preprocessor(
                {k: torch.from_numpy(v).float() for k, v in raw.items()} | {"task": ["x"] * len(raw[keys[0]])}
            )
        states = torch.cat([normed[k].float() for k in keys], dim=-1)
        skills = truth[e].skill_index
        starts = [0, *[k + 1 for k in ep["keyframes"][:-1]]]
        wordings = {
            "train": list(ep["instructions"]),
            "eval": [TASKS[n].phrase("eval") for n in ep["tasks"]],
        }
        for mode in ("chain", "subtask"):
            frames = _decision_frames(len(skills), starts if mode == "subtask" else [0], cfg.horizon)
            for phrasing in phrasings:
                texts = wordings[phrasing]
                tasks, windows, valid = [], [], []
                for f, s in frames:
                    k = sum(f >= x for x in starts) - 1  # the subtask this frame belongs to
                    tasks.append(texts[k] if mode == "subtask" else join_instructions(texts))
                    lo = max(s, f - t + 1)
                    w = torch.zeros(t, states.shape[-1])
                    w[t - (f - lo + 1) :] = states[lo : f + 1]
                    windows.append(w)
                    valid.append(torch.arange(t) >= t - (f - lo + 1))
                target = torch.tensor([int(skills[f]) for f, _ in frames])
                previous = torch.tensor(
                    [int(skills[f - cfg.horizon]) if f - cfg.horizon >= s else -1 for f, s in frames]
                )
                previous = torch.where(previous < 0, cfg.num_skills, previous)
                yield mode, phrasing, tasks, torch.stack(windows), torch.stack(valid), target, previous


def high_level_accuracy(
    checkpoint: str | Path, dataset_root: str | Path, episodes_file: str | Path, max_episodes: int = 200
) -> dict[str, float]:
    """LISA's skill accuracy at the decision frames of the demos (``demo_decisions``),
    {"<mode>/<phrasing>": accuracy} for mode in (chain, subtask) and phrasing in (train, eval)."""
    from kisa_lerobot.study.rollout import load_pretrained

    policy, pre, _ = load_pretrained(checkpoint)
    hits = {f"{m}/{p}": [] for m in ("chain", "subtask") for p in ("train", "eval")}
    for mode, phrasing, tasks, windows, valid, target, previous in demo_decisions(
        policy, pre, dataset_root, episodes_file, max_episodes
    ):
        memory = previous if policy.config.skill_memory else None
        chosen = policy.choose_skills(tasks, windows, valid, memory)
        hits[f"{mode}/{phrasing}"] += (chosen.cpu() == target).tolist()
    return {k: float(np.mean(v)) for k, v in hits.items()}


class _ChainTap:
    """``evaluate``'s vector env, seen through: the chain and subtask each row is on, and how each
    subtask attempt ended (``outcomes[(row, run, k)]``: True done, False failed)."""

    def __init__(self, vec):
        self.vec = vec
        n = vec.num_envs
        self.tasks: list[list[str] | None] = [None] * n
        self.k, self.run = [0] * n, [0] * n
        self.outcomes: dict[tuple[int, int, int], bool] = {}
        self._pending: list | None = None

    def __getattr__(self, name):
        return getattr(self.vec, name)

    def set_attr(self, name, values):
        if name == "pending_chain":
            self._pending = list(values)
        return self.vec.set_attr(name, values)

    def reset(self, *args, **kwargs):
        from kisa_lerobot.sim.playtable.chain_protocol import IDLE

        mask = (kwargs.get("options") or {}).get("reset_mask")
        rows = range(self.vec.num_envs) if mask is None else np.flatnonzero(mask)
        for i in rows:
            chain = self._pending[i] if self._pending else None
            if chain is not None:
                self.tasks[i] = None if isinstance(chain, str) and chain == IDLE else list(chain[1])
                self.k[i], self.run[i] = 0, self.run[i] + 1
        return self.vec.reset(*args, **kwargs)

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.vec.step(actions)
        for i, tasks in enumerate(self.tasks):
            if tasks is None:
                continue
            k = int(info["subtasks_done"][i])
            for done in range(self.k[i], k):
                self.outcomes[(i, self.run[i], done)] = True
            self.k[i] = k
            if (terminated[i] or truncated[i]) and k < len(tasks):
                self.outcomes[(i, self.run[i], k)] = False
        return obs, reward, terminated, truncated, info


class AdapterTap:
    """A chain policy adapter seen through (``tapped_rollout``'s ``tap``): everything goes to the
    wrapped ``adapter``; a subclass overrides ``act`` to record what it needs of ``env`` (the
    ``_ChainTap``) and the policy."""

    def __init__(self, adapter, env: _ChainTap):
        self.adapter, self.env = adapter, env

    def __getattr__(self, name):
        return getattr(self.adapter, name)

    def reset(self, batch_indices) -> None:
        self.adapter.reset(batch_indices)


class _SkillTap(AdapterTap):
    """A chain policy adapter that records, after every step, the skill LISA's high level has each
    live row executing (``policy.current_skills``), keyed by the row's subtask attempt."""

    def __init__(self, adapter, env: _ChainTap):
        super().__init__(adapter, env)
        self.chosen: dict[tuple[int, int, int], tuple[list[str], int, list[int]]] = {}

    def act(self, obs, instructions):
        actions = self.adapter.act(obs, instructions)
        current = self.adapter.policy.current_skills.tolist()
        env = self.env
        for i, text in enumerate(instructions):
            if text and env.tasks[i] is not None:
                key = (i, env.run[i], env.k[i])
                self.chosen.setdefault(key, (env.tasks[i], env.k[i], []))[2].append(int(current[i]))
        return actions


def summarise_skill_choices(
    attempts: Sequence[tuple[Sequence[str], int, Sequence[int], bool]], skill_names: Sequence[str]
) -> dict[str, float]:
    """What the high level chose while each subtask attempt ran. ``attempts``: (the chain's tasks,
    the subtask k, the skill executed at each of its steps, whether it was done).

    - ``right_skill_steps``: share of steps executing the subtask's own skill;
    - ``right_skill_done`` / ``right_skill_failed``: that share averaged over done / failed attempts;
    - ``failed_right_skill``: share of failed attempts that ran the right skill most (>= half) of their
      steps: the low level failed; the rest failed on the high level's choice, split by the skill it ran
      most: ``failed_earlier_clause`` (a subtask of this chain already done), ``failed_later_clause``
      (one still to come), ``failed_other_skill`` (no clause of this chain);
    - ``handover_steps``: median steps from a later subtask's start (k >= 1) to its first step on its own
      skill (NaN if none), ``handover_never``: share of those attempts that never reached it."""
    names = list(skill_names)

    def skill(task: str) -> int:
        return names.index(TASKS[task].skill)

    shares: dict[bool, list[float]] = {True: [], False: []}
    right_steps = total_steps = 0
    kinds = {"right": 0, "earlier": 0, "later": 0, "other": 0}
    handover, never = [], 0
    for tasks, k, chosen, done in attempts:
        if not chosen:
            continue
        target = skill(tasks[k])
        hits = [c == target for c in chosen]
        right_steps += sum(hits)
        total_steps += len(hits)
        share = sum(hits) / len(hits)
        shares[done].append(share)
        if not done:
            if share >= 0.5:
                kinds["right"] += 1
            else:
                wrong = max(set(c for c in chosen if c != target), key=chosen.count)
                if wrong in {skill(t) for t in tasks[:k]}:
                    kinds["earlier"] += 1
                elif wrong in {skill(t) for t in tasks[k + 1 :]}:
                    kinds["later"] += 1
                else:
                    kinds["other"] += 1
        if k >= 1:
            if any(hits):
                handover.append(hits.index(True))
            else:
                never += 1
    failed = len(shares[False])

    def mean(v) -> float:
        return float(np.mean(v)) if len(v) else float("nan")

    return {
        "attempts": float(len(shares[True]) + failed),
        "failed": float(failed),
        "right_skill_steps": right_steps / total_steps if total_steps else float("nan"),
        "right_skill_done": mean(shares[True]),
        "right_skill_failed": mean(shares[False]),
        "failed_right_skill": kinds["right"] / failed if failed else float("nan"),
        "failed_earlier_clause": kinds["earlier"] / failed if failed else float("nan"),
        "failed_later_clause": kinds["later"] / failed if failed else float("nan"),
        "failed_other_skill": kinds["other"] / failed if failed else float("nan"),
        "handover_steps": float(np.median(handover)) if handover else float("nan"),
        "handover_never": never / (len(handover) + never) if handover or never else float("nan"),
    }


def tapped_rollout(
    checkpoint: str | Path,
    chains: Sequence,
    instruction_mode: str,
    phrasing: str,
    seed: int,
    num_envs: int,
    progress: bool,
    tap,
):
    """A LISA checkpoint trained on annotations run on ``chains`` under CALVIN's protocol, its vector env
    seen through ``_ChainTap`` and its adapter wrapped by ``tap(adapter, env)`` (a recorder of what the
    high level does): (the EvalResult, the env tap, the wrapped adapter)."""
    from kisa_lerobot.sim.playtable.evaluation import evaluate
    from kisa_lerobot.study.rollout import make_rollout_env

    adapter = _annotated_lisa(checkpoint)
    vec = make_rollout_env(num_envs, len(chains[0][1]), instruction_mode, phrasing=phrasing)
    env = _ChainTap(vec)
    policy = tap(adapter, env)
    try:
        res = evaluate(policy, env, list(chains), seed=seed, progress=progress)
    finally:
        vec.close()
    return res, env, policy


def closed_loop_skill_choice(
    checkpoint: str | Path,
    chains: Sequence,
    instruction_mode: str = "chain",
    phrasing: str = "eval",
    seed: int = 0,
    num_envs: int = 2,
    progress: bool = True,
) -> dict:
    """LISA's high level in its own closed loop: the checkpoint runs ``chains`` under CALVIN's protocol
    (as the study's evaluation does, instructed in ``phrasing``: "eval" held out, "train" the demos')
    and every step's executed skill is scored against the subtask the chain is on
    (``summarise_skill_choices``), plus the run's ``avg_len`` and ``confusions``: the commonest
    (subtask's skill, executed skill) pairs as shares of the wrong steps. Where teacher-forced accuracy
    (``high_level_accuracy``) reads the demos' states, this reads the states the policy itself reaches."""
    res, env, policy = tapped_rollout(
        checkpoint, chains, instruction_mode, phrasing, seed, num_envs, progress, _SkillTap
    )
    cfg = policy.adapter.policy.config
    attempts = [
        (tasks, k, chosen, env.outcomes.get(key, False)) for key, (tasks, k, chosen) in policy.chosen.items()
    ]
    return {
        "avg_len": float(res.avg_len),
        **summarise_skill_choices(attempts, cfg.skill_names),
        "confusions": skill_confusions(attempts, cfg.skill_names),
    }


def skill_confusions(
    attempts: Sequence[tuple[Sequence[str], int, Sequence[int], bool]],
    skill_names: Sequence[str],
    top: int = 6,
) -> dict[str, float]:
    """{"<subtask's skill> -> <executed skill>": share of all wrong steps}, the ``top`` commonest."""
    names = list(skill_names)
    pairs: Counter[str] = Counter()
    for tasks, k, chosen, _ in attempts:
        target = TASKS[tasks[k]].skill
        pairs.update(f"{target} -> {names[c]}" for c in chosen if names[c] != target)
    total = sum(pairs.values())
    return {pair: n / total for pair, n in pairs.most_common(top)}


# the tasks that move one joint: the joint's index in scene_obs, the direction, its range and the
# movement the task's oracle needs
JOINT_TASKS = {
    "open_drawer": (DRAWER, 1, DRAWER_RANGE, DRAWER_DELTA),
    "close_drawer": (DRAWER, -1, DRAWER_RANGE, DRAWER_DELTA),
    "move_slider_right": (SLIDER, 1, DOOR_RANGE, SLIDER_DELTA),
    "move_slider_left": (SLIDER, -1, DOOR_RANGE, SLIDER_DELTA),
}


def joint_start(task: str, scene_obs: np.ndarray, margin: float = 0.1) -> str:
    """ "end" when the task's joint starts within ``margin`` of its range from the end the task moves
    it away from (a closed drawer to open), else "part-way"."""
    index, direction, span, _ = JOINT_TASKS[task]
    q = float(scene_obs[index]) / span
    return "end" if (q < margin if direction > 0 else q > 1 - margin) else "part-way"


class _OracleStartTap(AdapterTap):
    """A chain policy adapter whose high level decides the oracle's skill of the subtask, keeping the
    scene state each subtask attempt started from: ``starts[(row, run, k)] = (task, scene_obs)``, the
    observation the attempt's first action was chosen on, and for a joint task the farthest its joint
    got the task's way: ``reach[(row, run, k)]`` (m)."""

    def __init__(self, adapter, env: _ChainTap):
        super().__init__(adapter, env)
        decide_oracle_skills(adapter.policy)
        self.starts: dict[tuple[int, int, int], tuple[str, np.ndarray]] = {}
        self.reach: dict[tuple[int, int, int], float] = {}

    def act(self, obs, instructions):
        env = self.env
        for i, text in enumerate(instructions):
            tasks, k = env.tasks[i], env.k[i]
            if text and tasks is not None and k < len(tasks):
                key = (i, env.run[i], k)
                scene = obs["environment_state"][i]
                if key not in self.starts:
                    self.starts[key] = (tasks[k], np.array(scene))
                if tasks[k] in JOINT_TASKS:
                    index, direction = JOINT_TASKS[tasks[k]][:2]
                    moved = direction * float(scene[index] - self.starts[key][1][index])
                    self.reach[key] = max(self.reach.get(key, 0.0), moved)
        return self.adapter.act(obs, instructions)


def oracle_skill_chains(
    checkpoint: str | Path, chains: Sequence, seed: int = 0, num_envs: int = 2, progress: bool = True
) -> dict:
    """A LISA checkpoint trained on annotations on ``chains`` in subtask mode (held-out phrasings), each
    decision the oracle's skill of the subtask: ``avg_len``, ``task_attempts`` / ``task_successes`` and
    ``joint_start`` ({task: {"end" | "part-way": [successes, attempts]}} for ``JOINT_TASKS``) and
    ``joint_shortfall`` ({task: {"end" | "part-way": [m, ...]}}: how far short of its oracle's threshold
    each failed attempt's joint stayed, the last step excepted; near zero is a low level that stops
    just short, the whole threshold one that never moved it). Set beside the study's own subtask-mode
    result, the difference is what the high level costs; set beside ``oracle_skill_success``
    (one-task episodes), what the states a chain leaves behind cost."""
    res, env, tap = tapped_rollout(
        checkpoint, chains, "subtask", "eval", seed, num_envs, progress, _OracleStartTap
    )
    split: dict[str, dict[str, list[int]]] = {t: {"end": [0, 0], "part-way": [0, 0]} for t in JOINT_TASKS}
    short: dict[str, dict[str, list[float]]] = {t: {"end": [], "part-way": []} for t in JOINT_TASKS}
    for key, done in env.outcomes.items():
        task, scene = tap.starts.get(key, (None, None))
        if task in JOINT_TASKS:
            where = joint_start(task, scene)
            split[task][where][0] += int(done)
            split[task][where][1] += 1
            if not done:
                short[task][where].append(round(JOINT_TASKS[task][3] - tap.reach.get(key, 0.0), 4))
    return {
        "avg_len": float(res.avg_len),
        "task_attempts": {t: int(n) for t, n in res.task_attempts.items() if n},
        "task_successes": {t: int(res.task_successes[t]) for t, n in res.task_attempts.items() if n},
        "joint_start": split,
        "joint_shortfall": short,
    }
