"""Quickstart: build a small synthetic LeRobot dataset, write its annotated copy, read it back.

Shows the dataset layer end to end on real files (video encoding, the three annotation columns,
``meta/skills.json``, LeRobot-native subtask rows) in well under a minute:

    kisa-quickstart --output_dir=outputs/quickstart --num_episodes=3   # kisa_lerobot.commands.quickstart
"""

import shutil
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass
class QuickstartConfig:
    output_dir: str = "outputs/quickstart"  # gets source/ (synthetic dataset) and annotated/
    num_episodes: int = 3
    seed: int = 0  # segment lengths and skills are drawn from it
    fps: int = 10


def run(cfg: QuickstartConfig) -> dict:
    from lerobot.datasets.language_render import active_at

    from kisa_lerobot.data.dataset_io import open_dataset
    from kisa_lerobot.data.ground_truth import read_annotations, read_skills_metadata
    from kisa_lerobot.data.synthetic import make_synthetic_dataset
    from kisa_lerobot.data.writer import default_provenance, write_annotated_dataset

    t0 = time.perf_counter()
    out = Path(cfg.output_dir)
    source_root = out / "source"
    if source_root.exists():  # the quickstart owns this folder: rebuild it from the seed
        shutil.rmtree(source_root)
    source, truth, library = make_synthetic_dataset(
        source_root, num_episodes=cfg.num_episodes, segment_lengths=None, fps=cfg.fps, seed=cfg.seed
    )
    annotated_root = write_annotated_dataset(
        source,
        truth,
        library,
        out / "annotated",
        repo_id="local/synthetic_annotated",
        provenance=default_provenance(annotator="ground_truth", parameters={"seed": cfg.seed}),
        overwrite=True,
    )
    annotated = open_dataset(root=annotated_root)
    back = read_annotations(annotated)
    if back.keys() != truth.keys() or any(back[e] != truth[e] for e in truth):
        raise RuntimeError("The annotations read back differ from the ground truth that was written.")

    # what LeRobot's own renderer says at the first frame of every segment of episode 0
    ep0 = annotated.meta.episodes[0]
    item0 = annotated[int(ep0["dataset_from_index"])]
    rows = item0["language_persistent"]
    lo = int(ep0["dataset_from_index"])
    subtasks = []
    for seg in back[0].segments:  # query with the stored float32 timestamp of the segment's first frame
        t = float(annotated[lo + seg.start]["timestamp"])
        subtasks.append((seg.start, active_at(t, persistent=rows, style="subtask")["content"]))
    summary = {
        "source": str(source_root),
        "annotated": str(annotated_root),
        "episodes": annotated.meta.total_episodes,
        "frames": annotated.meta.total_frames,
        "segments": sum(len(a.segments) for a in back.values()),
        "keyframes": sum(len(a.keyframes) for a in back.values()),
        "skills": list(library.names),
        "episode0_task": item0["task"],
        "episode0_subtasks": subtasks,
        "provenance": read_skills_metadata(annotated_root)["provenance"],
        "seconds": round(time.perf_counter() - t0, 1),
    }
    return summary
