"""The generalisation splits of Playtable (the paper's Table 2 levels), made with
`kisa-playtable-demos` options from one standard training split:

- train: chains of 2-10 of all 34 tasks, the training look (`--variation=none`), the training
  hand, never containing a held-out composition: `--compositions=l2` (held_out=exclude, the
  default);
- L1, unseen objects and scenes: `--variation=all` (block shades and colours outside the training
  palette, shapes and sizes, furniture colours and textures, lighting, camera jitter, placements
  outside the training ranges), compositions drawn as in training;
- L2, unseen compositions and horizons: `--compositions=l2 --held_out=require`: every demo holds at
  least one ordered task pair that no training demo holds; chains of 2-10, and a long-horizon set
  with `--min_tasks=8 --max_tasks=10`;
- L3, another embodiment: `--embodiment=arm` (other fingers, a wrist and forearm in view, the static
  camera moved).

Test splits use their own seeds (`--seed`), apart from the training split's. The held-out pairs
below span six of CALVIN's eleven categories and are common enough (each starts a consecutive pair
in 2-3 % of sampled chains of 2-10 tasks; together about 14 % of those chains hold one) that a
test split that requires one is cheap to draw.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable
from dataclasses import dataclass, field

import numpy as np

from kisa_lerobot.sim.playtable.state import SymbolicState
from kisa_lerobot.sim.playtable.tasks import TASKS

L2_PAIRS: tuple[tuple[str, str], ...] = (
    ("move_slider_right", "open_drawer"),
    ("turn_off_led", "move_slider_left"),
    ("lift_blue_block_table", "stack_block"),
    ("close_drawer", "turn_on_led"),
    ("turn_off_lightbulb", "rotate_pink_block_right"),
    ("push_red_block_left", "move_slider_right"),
)
COMPOSITION_SETS: dict[str, tuple[tuple[str, ...], ...]] = {"l2": L2_PAIRS}


def composition_set(name: str) -> tuple[tuple[str, ...], ...]:
    """The ordered compositions of a named set (DemoConfig.compositions)."""
    if name not in COMPOSITION_SETS:
        raise ValueError(f"Unknown composition set {name!r}; use one of {sorted(COMPOSITION_SETS)}.")
    comps = COMPOSITION_SETS[name]
    unknown = sorted({t for c in comps for t in c} - set(TASKS))
    if unknown:  # pragma: no cover - guarded by the tests
        raise AssertionError(f"Composition set {name!r} names unknown tasks {unknown}.")
    return comps


def contains_composition(tasks, compositions) -> bool:
    """Whether the ordered task list holds any of `compositions` as consecutive tasks."""
    tasks = list(tasks)
    for comp in compositions:
        n = len(comp)
        if any(tuple(tasks[i : i + n]) == tuple(comp) for i in range(len(tasks) - n + 1)):
            return True
    return False


def draw_chain(
    rng: np.random.Generator,
    length: int,
    tasks: Iterable[str] | None = None,
    exclude: Collection[tuple[str, ...]] = (),
    require: Collection[tuple[str, ...]] = (),
    attempts: int = 1000,
) -> tuple[SymbolicState, list[str]] | None:
    """A start state and a chain of `length` tasks (chains.sample_chain) holding none of the
    `exclude` compositions and, if `require` is given, at least one of those; redrawn up to
    `attempts` times, None if every draw failed."""
    from kisa_lerobot.sim.playtable.chains import sample_chain

    tasks = None if tasks is None else tuple(tasks)
    for _ in range(attempts):
        state, chain = sample_chain(rng, length=length, tasks=tasks)
        if not contains_composition(chain, exclude) and (not require or contains_composition(chain, require)):
            return state, chain
    return None


@dataclass
class HoldOutConfig:
    """``python -m kisa_lerobot.commands.playtable_holdout``: one training split from existing Playtable
    splits (e.g. the chunks of a learning curve), without the episodes that hold a held-out
    composition, so that demos generated before a composition was held out can still train a model
    tested on it."""

    sources: list[str] = field(default_factory=list)
    output_dir: str = "outputs/playtable_heldout/train"
    compositions: str = "l2"
    repo_id: str = "local/playtable_heldout_train"


def hold_out_compositions(cfg: HoldOutConfig) -> dict:
    """Merge ``cfg.sources`` (LeRobot's merge_datasets) without their episodes that hold one of the
    named compositions (delete_episodes), carrying the Playtable meta files along; the output appears
    atomically. Returns {"kept", "dropped", "output_dir"}."""
    import json
    import os
    import shutil
    import tempfile
    from pathlib import Path

    import av
    from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets

    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.data.backend_probe import quiet_backend_probe
    from kisa_lerobot.data.ffmpeg_log import ffmpeg_log_level
    from kisa_lerobot.sim.playtable.dataset_layout import EPISODES_META_FILE, SCENE_META_FILE

    if not cfg.sources:
        raise ValueError("sources is empty; give the splits to merge, e.g. --sources='[a/train,b/train]'.")
    comps = composition_set(cfg.compositions)
    out = Path(cfg.output_dir)
    if out.exists():
        raise FileExistsError(f"{out} already exists; choose another output_dir.")
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        kept_ds, summaries, dropped, skills = [], [], 0, None
        for i, src in enumerate(cfg.sources):
            src = Path(src)
            eps = json.loads((src / EPISODES_META_FILE).read_text(encoding="utf-8"))
            doc = (src / "meta" / "skills.json").read_text(encoding="utf-8")
            if skills is not None and json.loads(doc)["skills"] != json.loads(skills)["skills"]:
                raise ValueError(
                    f"{src} has another skill library than {cfg.sources[0]}; merge splits of one task set."
                )
            skills = skills or doc
            bad = [e["episode_index"] for e in eps if contains_composition(e["tasks"], comps)]
            dropped += len(bad)
            if len(bad) == len(eps):  # LeRobot cannot delete every episode: the source adds nothing
                continue
            ds = open_dataset(None, root=src)
            if bad:
                with quiet_backend_probe():  # LeRobot's edits reopen their outputs without a backend
                    ds = delete_episodes(
                        ds, bad, output_dir=work / f"source_{i}", repo_id=f"{cfg.repo_id}_{i}"
                    )
            kept_ds.append(ds)
            summaries += [
                dict(e, source=str(src.resolve()), source_episode=e["episode_index"])
                for e in eps
                if e["episode_index"] not in bad
            ]
        if not kept_ds:
            raise ValueError(
                f"Every episode of {cfg.sources} holds a composition of {cfg.compositions!r}; nothing is left "
                "to merge. Give splits generated with --compositions (which keeps those pairs out)."
            )
        with quiet_backend_probe(), ffmpeg_log_level(av.logging.ERROR):  # no INFO line per muxed video
            merge_datasets(kept_ds, output_repo_id=cfg.repo_id, output_dir=work / "merged")
        for k, s in enumerate(summaries):
            s["episode_index"] = k
        merged = work / "merged"
        (merged / "meta" / "skills.json").write_text(skills, encoding="utf-8")
        (merged / EPISODES_META_FILE).write_text(json.dumps(summaries, indent=1), encoding="utf-8")
        scene_file = Path(cfg.sources[0]) / SCENE_META_FILE
        scene = json.loads(scene_file.read_text(encoding="utf-8")) if scene_file.exists() else {}
        scene.update(
            sources=[str(Path(s).resolve()) for s in cfg.sources],
            compositions=cfg.compositions,
            excluded_compositions=sorted({*map(tuple, scene.get("excluded_compositions", [])), *comps}),
            dropped_episodes=dropped,
        )
        (merged / SCENE_META_FILE).write_text(json.dumps(scene, indent=1), encoding="utf-8")
        os.replace(merged, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"kept": len(summaries), "dropped": dropped, "output_dir": out}
