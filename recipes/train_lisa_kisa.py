"""The paper's policy study (Table 4) on Playtable, end to end, in one command:

    .venv/bin/python recipes/train_lisa_kisa.py --preset quick          # the README's main job, CPU
    .venv/bin/python recipes/train_lisa_kisa.py --preset full           # paper-like counts (GPU if present)
    .venv/bin/python recipes/train_lisa_kisa.py --preset quick --policy_steps=300 --eval_chains=50

Stages (each writes under ``--output_dir``, records its config in ``stage_config.json`` beside its
outputs and a ``.done`` marker last; a rerun skips finished stages and refuses to mix configs):

  a. demos/labelled, demos/policy, eval_chains: Playtable demonstrations with ground truth — a
     labelled set (train + held-out val) for KISA, a larger set for the policies (disjoint episode
     seeds), and the list of 5-task evaluation chains;
  b. kisa: KISA trained on the labelled set (``kisa_lerobot.pipeline.training.run_training``);
  c. policy_data/{ground_truth,kisa,weak}: state-only copies of the policy demos whose skill
     columns come from the oracle (upper bound), from KISA, and from the weak annotator
     (``kisa_lerobot.study.weak``: FT- similarities; UVD keyframes without ``--align_to_task``).
     Every preset aligns both annotators to each demo's chain instruction (``--align_to_task``):
     the instruction names the segments and their order, the annotator places the boundaries;
  d. policies/<method>/seed<k>: LCBC, LISA (vq), LISA+weak, LISA+KISA, LISA+GT with ``lerobot-train``;
  e. eval/<method>/seed<k>: all on the same chains and env seeds, CALVIN protocol (5-chains);
  f. results: results.md (Table-4 style, mean ± std over seeds), results.csv, results.png.

How the small presets train, and why (figures in docs/results.md): policies read state-only copies
of the demos (no cameras, no language rows) through ``--dataset.streaming=true``, which is far cheaper
per sample on a CPU than LeRobot's map-style dataset; LeRobot's streaming shuffle buffer is made to
hold the whole policy dataset (``--train_full_shuffle``, ``kisa_lerobot.study.shuffle_buffer``),
since its 1000-frame default draws each batch from the last few episodes read; dropout 0, a cosine
lr decay from 3e-3 and a state-only history (``--policy.action_history=false``: with few demos a
decision transformer that sees its past actions copies them). All runs of a stage go through one
warm server (``kisa_lerobot.study.warm_train``) that imports LeRobot and MiniLM once and forks a
child per run calling LeRobot's own ``lerobot_train.main()`` with the recorded argv. The small
presets use Playtable's 8 articulated tasks (``--task_set``): tens of demos cannot teach a policy
all 34. Every run writes its stage wall times to ``wall_times.json``; ``--preset full`` has not been
run (its runtime estimate is in docs/results.md).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from kisa_lerobot.study.stages import Stage, run_stage  # noqa: E402

ALL_METHODS = ["lcbc", "lisa", "lisa_weak", "lisa_kisa", "lisa_gt"]

# Every count a preset sets; any of them can be overridden on the command line.
PRESETS: dict[str, dict[str, Any]] = {
    "ci": dict(
        labelled_episodes=3,
        labelled_val_episodes=1,
        policy_episodes=3,
        min_tasks=2,
        max_tasks=3,
        task_set="articulated",
        demo_perturb=0.0,
        demo_video_codec="libsvtav1",
        static_size=64,
        demo_workers=1,
        kisa_steps=8,
        kisa_lr=3e-3,
        kisa_lr_schedule="constant",
        kisa_peak_criterion="f1",
        kisa_batch_size=4,
        kisa_width=32,
        kisa_layers=1,
        kisa_heads=2,
        kisa_image_size=64,
        kisa_num_frames=30,
        kisa_motion=False,
        kisa_camera_key="observation.images.static",
        align_to_task=True,
        weak_ft_steps=20,
        policy_seeds=1,
        policy_steps=2,
        policy_batch_size=8,
        policy_lr=1e-3,
        skill_predictor_lr=1e-3,
        train_streaming=True,
        train_full_shuffle=True,
        policy_dropout=0.0,
        policy_lr_schedule="cosine",
        policy_action_history=False,
        lisa_instruction_view="clauses",
        train_jobs=2,
        train_num_workers=1,
        eval_chains=2,
        eval_envs=2,
    ),
    "quick": dict(
        labelled_episodes=48,
        labelled_val_episodes=12,
        policy_episodes=100,
        min_tasks=2,
        max_tasks=5,
        task_set="articulated",
        demo_perturb=0.0,
        demo_video_codec="libsvtav1",
        static_size=64,
        demo_workers=2,
        kisa_steps=150,
        kisa_lr=1e-3,
        kisa_lr_schedule="constant",
        kisa_peak_criterion="f1",
        kisa_batch_size=8,
        kisa_width=128,
        kisa_layers=2,
        kisa_heads=4,
        kisa_image_size=64,
        kisa_num_frames=50,
        kisa_motion=False,
        kisa_camera_key="observation.images.static",
        align_to_task=True,
        weak_ft_steps=300,
        policy_seeds=3,
        policy_steps=600,
        policy_batch_size=64,
        policy_lr=3e-3,
        skill_predictor_lr=1e-3,
        train_streaming=True,
        train_full_shuffle=True,
        policy_dropout=0.0,
        policy_lr_schedule="cosine",
        policy_action_history=False,
        lisa_instruction_view="clauses",
        train_jobs=2,
        train_num_workers=1,
        eval_chains=12,
        eval_envs=2,
    ),
    "full": dict(
        labelled_episodes=200,
        labelled_val_episodes=40,
        policy_episodes=1000,
        min_tasks=2,
        max_tasks=10,
        task_set="all",
        demo_perturb=0.0,
        demo_video_codec="libsvtav1",
        static_size=128,
        demo_workers=2,
        kisa_steps=2000,
        kisa_lr=1e-4,
        kisa_lr_schedule="constant",
        kisa_peak_criterion="f1",
        kisa_batch_size=32,
        kisa_width=256,
        kisa_layers=2,
        kisa_heads=4,
        kisa_image_size=112,
        kisa_num_frames=100,
        kisa_motion=False,
        kisa_camera_key="observation.images.static",
        align_to_task=True,
        weak_ft_steps=2000,
        policy_seeds=3,
        policy_steps=20000,
        policy_batch_size=128,
        policy_lr=1e-4,
        skill_predictor_lr=1e-5,
        train_streaming=False,
        train_full_shuffle=False,
        policy_dropout=None,
        policy_lr_schedule="constant",
        policy_action_history=True,
        lisa_instruction_view="tokens",
        train_jobs=1,
        train_num_workers=4,
        eval_chains=1000,
        eval_envs=2,
    ),
}


@dataclass
class StudyConfig:
    preset: str = "quick"
    """ci (the test), quick (the README's main job, minutes on 2 cores) or full (paper-like counts)."""
    output_dir: str | None = None
    """Default: outputs/lisa_kisa_study/<preset>."""
    seed: int = 0
    """Base seed: demos, KISA, the weak annotator; policy seeds are 0..policy_seeds-1."""
    methods: list[str] = field(default_factory=lambda: list(ALL_METHODS))
    instruction_mode: str = "chain"
    """chain (the chain's instruction once, as the demos are labelled) or subtask (CALVIN's original)."""
    eval_seed: int = 1000
    device: str = "auto"
    """auto = CUDA when available (KISA and lerobot-train), else CPU; evaluation runs on CPU."""
    torch_threads: int = 2
    progress: bool = True
    # --- counts; None = the preset's value
    labelled_episodes: int | None = None
    labelled_val_episodes: int | None = None
    policy_episodes: int | None = None
    min_tasks: int | None = None
    max_tasks: int | None = None
    task_set: str | None = None
    """Playtable tasks of the demos and the evaluation chains: "all" (CALVIN's 34, the full preset) or
    "articulated" (the 8 drawer / sliding-door / switch / button tasks, the small presets)."""
    demo_perturb: float | None = None
    """DART-style demos (DemoConfig.perturb_actions): the experts execute N(0, this)-perturbed moves and
    the demos record the clean action, so policies see corrections from off-path states."""
    demo_video_codec: str | None = None
    """The demos' camera codec (DemoConfig.video_codec): "libsvtav1" (LeRobot's default) or "h264"."""
    static_size: int | None = None
    demo_workers: int | None = None
    kisa_steps: int | None = None
    kisa_lr: float | None = None
    """AdamW lr of KISA (paper 1e-4; the small presets use more to converge in few steps)."""
    kisa_lr_schedule: str | None = None
    """KISA's --loop.lr_schedule: 'constant' (paper, every preset) or 'cosine' (decay to 0 over
    kisa_steps)."""
    kisa_peak_criterion: str | None = None
    """How KISA's peak parameters are chosen on the labelled validation demos (--peak_search.criterion):
    'f1' (keyframe F1@100, every preset) or 'f1_top1' (mean of F1@100 and per-frame top-1, which
    cuts the labels into more, shorter segments)."""
    kisa_batch_size: int | None = None
    kisa_width: int | None = None
    kisa_layers: int | None = None
    kisa_heads: int | None = None
    kisa_image_size: int | None = None
    kisa_num_frames: int | None = None
    kisa_motion: bool | None = None
    """KISA's temporal module also reads each frame's change since the previous one (kisa-train
    --motion; off in every preset, as in the paper: better labels, no policy gain at the small
    presets' budget)."""
    kisa_camera_key: str | None = None
    """The camera(s) KISA and the weak annotator watch; several joined with '+', e.g.
    "observation.images.static+observation.images.gripper" (the demos then also render the gripper
    camera; better library-wide labels at some minutes more per run, no policy gain in the small
    presets)."""
    align_to_task: bool | None = None
    """KISA and the weak annotator label each policy demo's segments with the skills its chain
    instruction names, in order, and only place the boundaries (kisa-annotate --align_to_task; every
    preset). False: the paper's setting, skills chosen from the whole library by the confidence peaks.
    results.md also reports an instruction-only reference (the same alignment with no similarities,
    segment lengths from the labelled demos' durations alone)."""
    weak_ft_steps: int | None = None
    policy_seeds: int | None = None
    policy_steps: int | None = None
    policy_batch_size: int | None = None
    policy_lr: float | None = None
    """LCBC / LISA low-level Adam lr (paper 1e-4; the small presets use 3e-3, decayed, to learn in few steps)."""
    skill_predictor_lr: float | None = None
    """LISA's skill-predictor lr (paper 1e-5, i.e. 10x below the policy's; the small presets use 1e-3,
    since at 1e-5 the high level barely moves in a few hundred steps)."""
    policy_lr_schedule: str | None = None
    """'constant' (paper) or 'cosine' (decay over the run to 0; --policy.lr_schedule). The small presets
    decay, which is what makes a short CPU run usable."""
    policy_action_history: bool | None = None
    """Past actions as decision-transformer tokens (paper: True). The small presets use False: with
    few demos the model copies its previous action."""
    lisa_instruction_view: str | None = None
    """What every LISA variant's skill predictor reads of the chain instruction: 'tokens' (paper) or
    'clauses' (one MiniLM embedding per clause; --policy.instruction_view). LCBC is unchanged."""
    train_streaming: bool | None = None
    """lerobot-train --dataset.streaming (small presets: much cheaper data loading on CPU, local shuffle)."""
    train_full_shuffle: bool | None = None
    """With streaming: LeRobot's shuffle buffer holds the whole policy dataset, so batches are uniform
    draws instead of the last few episodes read (kisa_lerobot.study.shuffle_buffer; CPU runs only)."""
    policy_dropout: float | None = None
    """Transformer dropout of LCBC and LISA (None: the policies' 0.1, paper). The small presets use 0,
    which their short runs fit better."""
    train_jobs: int | None = None
    train_num_workers: int | None = None
    eval_chains: int | None = None
    eval_envs: int | None = None


@dataclass(frozen=True)
class Resolved:
    """The config with the preset applied: every count set."""

    values: dict[str, Any]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.values[name]
        except KeyError as e:
            raise AttributeError(name) from e


def resolve(cfg: StudyConfig) -> Resolved:
    if cfg.preset not in PRESETS:
        raise ValueError(f"--preset must be one of {sorted(PRESETS)}, got {cfg.preset!r}.")
    unknown = [m for m in cfg.methods if m not in ALL_METHODS]
    if unknown or not cfg.methods:
        raise ValueError(f"--methods must be a non-empty subset of {ALL_METHODS}, got {cfg.methods}.")
    if cfg.instruction_mode not in ("chain", "subtask"):
        raise ValueError(f"--instruction_mode must be chain or subtask, got {cfg.instruction_mode!r}.")
    values = {f.name: getattr(cfg, f.name) for f in fields(cfg)}
    for k, v in PRESETS[cfg.preset].items():
        if values[k] is None:
            values[k] = v
    values["output_dir"] = str(Path(cfg.output_dir or f"outputs/lisa_kisa_study/{cfg.preset}").resolve())
    from kisa_lerobot.sim.playtable.tasks import task_set

    task_set(values["task_set"])  # an unknown --task_set fails before any stage runs
    if values["device"] == "auto":
        import torch

        values["device"] = "cuda" if torch.cuda.is_available() else "cpu"
    return Resolved(values)


# ---------------------------------------------------------------------------------------- stages
def _demo_config(r: Resolved, name: str, out: Path, seed: int, train: int, test: int):
    from kisa_lerobot.encoders.embed import split_camera_key
    from kisa_lerobot.sim.playtable.demos import GRIPPER_KEY, DemoConfig, balanced_shard_size

    return DemoConfig(
        output_dir=str(out),
        repo_id=f"local/playtable_{name}",
        train_episodes=train,
        test_episodes=test,
        min_tasks=r.min_tasks,
        max_tasks=r.max_tasks,
        task_set=r.task_set,
        perturb_actions=r.demo_perturb,
        seed=seed,
        static_size=r.static_size,
        video_codec=r.demo_video_codec,
        gripper_camera=GRIPPER_KEY in split_camera_key(r.kisa_camera_key),
        shard_size=balanced_shard_size([train, test], max(1, r.demo_workers)),
        workers=r.demo_workers,
        contact_sheet=True,
    )


def stage_demos(r: Resolved, root: Path) -> dict[str, Path]:
    """a. Labelled (KISA train + val) and policy demos; episode seeds come from disjoint streams
    (base seeds 2s and 2s+1 through numpy's SeedSequence), so no episode appears in both."""
    from kisa_lerobot.sim.playtable.demos import generate_demos

    out = {}
    for name, seed, train, test in (
        ("labelled", 2 * r.seed, r.labelled_episodes, r.labelled_val_episodes),
        ("policy", 2 * r.seed + 1, r.policy_episodes, 0),
    ):
        d = root / "demos" / name
        cfg = _demo_config(r, name, d / "data", seed, train, test)
        res = run_stage(Stage(f"demos/{name}", d, asdict(cfg)), lambda cfg=cfg: _paths(generate_demos(cfg)))
        out.update({f"{name}_{k}": Path(v) for k, v in res.items()})
    return out


def _paths(d: dict) -> dict[str, str]:
    return {k: str(v) for k, v in d.items()}


def stage_chains(r: Resolved, root: Path) -> Path:
    from kisa_lerobot.sim.playtable.chains import sample_chains
    from kisa_lerobot.sim.playtable.tasks import task_set
    from kisa_lerobot.study.rollout import save_chains

    d = root / "eval_chains"
    conf = {"num_chains": r.eval_chains, "seed": r.eval_seed, "length": 5, "task_set": r.task_set}

    def work():
        chains = sample_chains(r.eval_chains, r.eval_seed, 5, tasks=task_set(r.task_set))
        path = save_chains(chains, d / "chains.json")
        return {"chains": str(path)}

    return Path(run_stage(Stage("eval_chains", d, conf), work)["chains"])


def _train_config(r: Resolved, demos: dict[str, Path], out: Path, cache: Path):
    from kisa_lerobot.pipeline.predict import PeakSearchConfig
    from kisa_lerobot.pipeline.training import LoopConfig, TrainConfig

    steps = r.kisa_steps
    return TrainConfig(
        dataset_root=str(demos["labelled_train"]),
        val_root=str(demos["labelled_test"]),
        output_dir=str(out),
        cache_dir=str(cache),
        camera_key=r.kisa_camera_key,
        image_size=r.kisa_image_size,
        num_frames=r.kisa_num_frames,
        num_layers=r.kisa_layers,
        num_heads=r.kisa_heads,
        width=r.kisa_width,
        motion=r.kisa_motion,
        peak_search=PeakSearchConfig(criterion=r.kisa_peak_criterion),
        loop=LoopConfig(
            steps=steps,
            batch_size=r.kisa_batch_size,
            lr=r.kisa_lr,
            lr_schedule=r.kisa_lr_schedule,
            seed=r.seed,
            val_every=max(1, steps // 4),
            save_every=max(1, steps // 2),
            progress=r.progress,
        ),
        device=r.device,
    )


class Encoders:
    """The frozen backbones, loaded once and only if a stage needs them."""

    def __init__(self, r: Resolved):
        self.r = r
        self._vision = self._text = None

    @property
    def vision(self):
        if self._vision is None:
            from kisa_lerobot.encoders import make_vision_encoder

            self._vision = make_vision_encoder(
                "efficientnet-lite0", image_size=self.r.kisa_image_size, device=self.r.device
            )
        return self._vision

    @property
    def text(self):
        if self._text is None:
            from kisa_lerobot.encoders import make_text_encoder

            self._text = make_text_encoder("minilm", device=self.r.device)
        return self._text


def stage_kisa(r: Resolved, root: Path, demos: dict[str, Path], enc: Encoders) -> Path:
    """b. Train KISA on the labelled demos (validation = their held-out split)."""
    from kisa_lerobot.pipeline.checkpoint import CONFIG_FILE
    from kisa_lerobot.pipeline.training import run_training, summarize

    d = root / "kisa"
    ckpt = d / "checkpoint"
    cfg = _train_config(r, demos, ckpt, root / "embedding_cache")

    def work():
        cfg.resume = (ckpt / CONFIG_FILE).is_file()  # an interrupted run continues from its last save
        if not cfg.resume and ckpt.exists():
            shutil.rmtree(ckpt)
        result = run_training(cfg, enc.vision, enc.text)
        print(summarize(result))
        last = result.history[-1] if result.history else {}
        return {"checkpoint": str(ckpt), "step": result.step, "last": last}

    conf = json.loads(json.dumps(asdict(cfg), default=str))
    conf.pop("resume", None)
    return Path(run_stage(Stage("kisa", d, conf), work)["checkpoint"])


def _annotation_quality(pred: dict, truth: dict) -> dict[str, float]:
    """Table-1 figures of an annotator on the policy demos (whose oracle ground truth is known)."""
    import numpy as np

    from kisa_lerobot.metrics import aggregate, episode_metrics

    rows = [
        episode_metrics(
            p.keyframes,
            truth[e].keyframes,
            p.length,
            np.asarray(p.skill_index),
            np.asarray(truth[e].skill_index),
        )
        for e, p in pred.items()
    ]
    stats = aggregate(rows)
    return {k: stats[k]["mean"] for k in ("f1_100", "number_error", "top1") if k in stats}


def _instruction_only(ds, results: dict, annotator) -> dict:
    """The reference without vision: each demo split into the skills its task names by the KISA
    checkpoint's duration prior alone (``align_chain`` with no similarities)."""
    from kisa_lerobot.data.dataset_io import episode_task
    from kisa_lerobot.model.chain_alignment import align_chain, parse_chain
    from kisa_lerobot.pipeline.predict import to_native

    prior, config = annotator.checkpoint.chain_aligner()
    out = {}
    for e, a in results.items():
        order = parse_chain(episode_task(ds, e), annotator.library.aliases())
        seg = align_chain(None, order, a.sampled_indices, prior, config, len(annotator.library))
        out[e] = to_native(seg, a.sampled_indices, a.length).to_annotation(e)
    return out


def stage_policy_data(
    r: Resolved, root: Path, demos: dict[str, Path], kisa_ckpt: Path, enc: Encoders
) -> dict[str, dict]:
    """c. The policy demos without cameras, with oracle / KISA / weak skill columns."""
    from kisa_lerobot.study.policy_data import state_only_copy, write_variant

    base = root / "policy_data"
    video_root = demos["policy_train"]
    gt_dir = base / "ground_truth"
    gt = run_stage(
        Stage("policy_data/ground_truth", gt_dir, {"source": str(video_root)}),
        lambda: {
            "root": str(state_only_copy(video_root, gt_dir / "data", "local/playtable_policy_gt")),
            "repo_id": "local/playtable_policy_gt",
        },
    )
    out = {"ground_truth": gt}
    cache = root / "embedding_cache"

    def annotate_kisa():
        from kisa_lerobot.data import open_dataset, read_annotations
        from kisa_lerobot.pipeline.annotator import KisaAnnotator

        annotator = KisaAnnotator.from_pretrained(kisa_ckpt, device=r.device, vision_encoder=enc.vision)
        ds = open_dataset(None, root=video_root)
        results = dict(
            annotator.annotate_episodes(
                ds, cache_dir=cache, progress=r.progress, align_to_task=r.align_to_task
            )
        )
        pred = {e: a.to_episode_annotation(e) for e, a in results.items()}
        path = write_variant(
            gt["root"], pred, annotator.library, base / "kisa" / "data", "local/playtable_policy_kisa", "kisa"
        )
        truth = read_annotations(ds)
        out = {
            "root": str(path),
            "repo_id": "local/playtable_policy_kisa",
            "quality": _annotation_quality(pred, truth),
        }
        if r.align_to_task:
            out["quality_instruction_only"] = _annotation_quality(
                _instruction_only(ds, results, annotator), truth
            )
        return out

    def annotate_weak():
        from kisa_lerobot.data import open_dataset, read_annotations, read_skill_library
        from kisa_lerobot.encoders.cache import EmbeddingCache
        from kisa_lerobot.encoders.sampling import FrameSampling
        from kisa_lerobot.pipeline.episodes import load_labelled_episodes
        from kisa_lerobot.study.weak import WeakAnnotator, WeakAnnotatorConfig

        cfg = WeakAnnotatorConfig()
        cfg.ft.steps, cfg.ft.seed = r.weak_ft_steps, r.seed
        sampling = FrameSampling(num_frames=r.kisa_num_frames)
        labelled = open_dataset(None, root=demos["labelled_train"])
        library = read_skill_library(labelled.root)
        eps = load_labelled_episodes(
            labelled,
            read_annotations(labelled),
            enc.vision,
            r.kisa_camera_key,
            sampling,
            EmbeddingCache(cache),
            progress=r.progress,
        )
        weak = WeakAnnotator.fit(eps, enc.text.encode_texts(list(library.texts)), library, cfg, r.progress)
        chain = {}
        if r.align_to_task:
            val = open_dataset(None, root=demos["labelled_test"])
            val_eps = load_labelled_episodes(
                val, read_annotations(val), enc.vision, r.kisa_camera_key, sampling, EmbeddingCache(cache)
            )
            chain = weak.fit_chain_alignment(eps, val_eps)
        ds = open_dataset(None, root=video_root)
        pred = weak.annotate_dataset(
            ds, enc.vision, r.kisa_camera_key, sampling, cache, r.progress, r.align_to_task
        )
        path = write_variant(
            gt["root"],
            pred,
            library,
            base / "weak" / "data",
            "local/playtable_policy_weak",
            "weak:ft-aligned" if r.align_to_task else "weak:uvd+ft-",
            {**cfg.to_dict(), "chain_alignment": chain},
        )
        return {
            "root": str(path),
            "repo_id": "local/playtable_policy_weak",
            "quality": _annotation_quality(pred, read_annotations(ds)),
        }

    needed = _needed_variants(r.methods)
    if "kisa" in needed:
        out["kisa"] = run_stage(
            Stage(
                "policy_data/kisa",
                base / "kisa",
                {"source": str(video_root), "checkpoint": str(kisa_ckpt), "align_to_task": r.align_to_task},
            ),
            annotate_kisa,
        )
    if "weak" in needed:
        out["weak"] = run_stage(
            Stage(
                "policy_data/weak",
                base / "weak",
                {
                    "source": str(video_root),
                    "labelled": str(demos["labelled_train"]),
                    "ft_steps": r.weak_ft_steps,
                    "num_frames": r.kisa_num_frames,
                    "image_size": r.kisa_image_size,
                    "seed": r.seed,
                    "align_to_task": r.align_to_task,
                },
            ),
            annotate_weak,
        )
    return out


def _needed_variants(methods: list[str]) -> set[str]:
    from kisa_lerobot.study.policy_training import METHODS

    return {METHODS[m][2] for m in methods}


def stage_policies(r: Resolved, root: Path, data: dict[str, dict]) -> dict[str, dict[int, Path]]:
    """d. Every (method, seed) with lerobot-train; finished runs are skipped."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from kisa_lerobot.study.policy_training import METHODS, PolicyRun, train_runs, train_runs_warm

    runs, stages, out = [], {}, {m: {} for m in r.methods}
    for m in r.methods:
        variant = data[METHODS[m][2]]
        for seed in range(r.policy_seeds):
            d = root / "policies" / m / f"seed{seed}"
            run = PolicyRun(
                method=m,
                seed=seed,
                dataset_root=Path(variant["root"]),
                repo_id=variant["repo_id"],
                output_dir=d / "train",
                steps=r.policy_steps,
                batch_size=r.policy_batch_size,
                device=r.device,
                log_freq=max(1, min(50, r.policy_steps // 4)),
                num_workers=r.train_num_workers,
                lr=r.policy_lr,
                skill_predictor_lr=r.skill_predictor_lr,
                streaming=r.train_streaming,
                action_history=r.policy_action_history,
                instruction_view=r.lisa_instruction_view,
                dropout=r.policy_dropout,
                lr_schedule=r.policy_lr_schedule,
                shuffle_buffer=(
                    LeRobotDatasetMetadata(variant["repo_id"], root=variant["root"]).total_frames
                    if r.train_full_shuffle
                    else None
                ),
            )
            conf = {"command": run.command()[1:], "shuffle_buffer": run.shuffle_buffer}
            stage = Stage(f"policies/{m}/seed{seed}", d, conf)
            out[m][seed] = run.pretrained_dir
            if stage.is_done():
                print(f"[skip] {stage.name}: done ({d})")
                continue
            stage.record_start()
            runs.append(run)
            stages[(m, seed)] = stage
    if runs:
        print(f"[run ] {len(runs)} lerobot-train runs, {r.train_jobs} at a time")

        def done(run, seconds):
            stages[(run.method, run.seed)].mark_done(
                {"pretrained_model": str(run.pretrained_dir), "train_s": round(seconds, 1)}
            )

        launch = train_runs_warm if r.device == "cpu" else train_runs
        launch(runs, jobs=r.train_jobs, threads_per_job=1, on_done=done, progress=r.progress)
    return out


def stage_eval(r: Resolved, root: Path, chains_path: Path, ckpts: dict[str, dict[int, Path]]) -> dict:
    """e. Every checkpoint on the same chains and env seeds, in one vector env."""
    from kisa_lerobot.study.rollout import evaluate_checkpoint, load_chains, make_rollout_env

    chains = load_chains(chains_path)
    todo, files = [], {m: {} for m in ckpts}
    for m, per_seed in ckpts.items():
        for seed, ckpt in per_seed.items():
            d = root / "eval" / m / f"seed{seed}"
            conf = {
                "checkpoint": str(ckpt),
                "chains": str(chains_path),
                "num_chains": len(chains),
                "env_seed": r.eval_seed,
                "instruction_mode": r.instruction_mode,
            }
            stage = Stage(f"eval/{m}/seed{seed}", d, conf)
            files[m][seed] = d / "result.json"
            if stage.is_done():
                print(f"[skip] {stage.name}: done")
            else:
                todo.append((stage, ckpt, files[m][seed]))
    if todo:
        vec = make_rollout_env(min(r.eval_envs, len(chains)), 5, r.instruction_mode)
        try:
            for stage, ckpt, path in todo:
                print(f"[run ] {stage.name}")
                stage.record_start()
                res = evaluate_checkpoint(ckpt, vec, chains, seed=r.eval_seed, progress=r.progress)
                res.to_json(path)
                stage.mark_done({"avg_len": res.avg_len, "success_at": res.success_at, "wall_s": res.wall_s})
                print(f"       {res.summary()}")
        finally:
            vec.close()
    return files


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def stage_results(r: Resolved, root: Path, files: dict, data: dict) -> dict[str, Path]:
    """f. Table-4-style markdown + CSV and a bar plot (rebuilt whenever its inputs change)."""
    from kisa_lerobot.study.policy_training import METHOD_LABELS
    from kisa_lerobot.study.results import bar_plot, markdown_table, summarise_methods, write_csv

    d = root / "results"
    conf = {"eval_files": {m: {str(s): [str(p), _sha256(p)] for s, p in v.items()} for m, v in files.items()}}

    def work():
        labels = dict(METHOD_LABELS)
        if r.align_to_task:
            labels["lisa_weak"] = "LISA+weak (FT-, aligned)"
        summaries = summarise_methods(files, labels)
        quality = {k: v.get("quality") for k, v in data.items() if v.get("quality")}
        if data.get("kisa", {}).get("quality_instruction_only"):
            quality["instruction order + durations only, no vision"] = data["kisa"][
                "quality_instruction_only"
            ]
        notes = [
            f"preset `{r.preset}`: {r.policy_episodes} policy demos, {r.labelled_episodes} labelled demos for KISA, "
            f"{r.policy_steps} lerobot-train steps x batch {r.policy_batch_size}, {r.eval_chains} chains of 5 "
            f"({r.instruction_mode} instructions), env seed {r.eval_seed}; mean ± sample std over "
            f"{r.policy_seeds} policy seed(s).",
        ]
        if r.align_to_task:
            notes.append(
                "KISA and the weak annotator aligned to each demo's chain instruction (--align_to_task): "
                "the instruction names the segments and their order, the annotator places the boundaries."
            )
        for k, q in quality.items():
            notes.append(
                f"annotation quality of `{k}` on the policy demos: F1@100 {q.get('f1_100', float('nan')):.3f}, "
                f"number error {q.get('number_error', float('nan')):.2f}, top-1 {q.get('top1', float('nan')):.3f}"
            )
        text = markdown_table(summaries, "Playtable, CALVIN protocol (Table 4 style)", notes)
        d.mkdir(parents=True, exist_ok=True)
        (d / "results.md").write_text(text, encoding="utf-8")
        write_csv(summaries, d / "results.csv")
        bar_plot(summaries, d / "results.png")
        print(text)
        return {"md": str(d / "results.md"), "csv": str(d / "results.csv"), "png": str(d / "results.png")}

    return {k: Path(v) for k, v in run_stage(Stage("results", d, conf), work).items()}


# ------------------------------------------------------------------------------------------ main
def run(cfg: StudyConfig) -> dict[str, Path]:
    import torch

    r = resolve(cfg)
    torch.set_num_threads(r.torch_threads)
    logging.basicConfig(level=logging.WARNING)
    root = Path(r.output_dir)
    root.mkdir(parents=True, exist_ok=True)
    (root / "study_config.json").write_text(json.dumps(r.values, indent=2) + "\n", encoding="utf-8")
    t0, wall = time.time(), {}
    enc = Encoders(r)

    def timed(name, fn, *a):
        t = time.time()
        out = fn(*a)
        wall[name] = round(time.time() - t, 1)
        return out

    demos = timed("demos", stage_demos, r, root)
    chains = timed("eval_chains", stage_chains, r, root)
    needed = _needed_variants(r.methods)
    kisa = timed("kisa", stage_kisa, r, root, demos, enc) if "kisa" in needed else None
    data = timed("policy_data", stage_policy_data, r, root, demos, kisa, enc)
    ckpts = timed("policies", stage_policies, r, root, data)
    files = timed("eval", stage_eval, r, root, chains, ckpts)
    results = timed("results", stage_results, r, root, files, data)
    wall["total"] = round(time.time() - t0, 1)
    (root / "wall_times.json").write_text(json.dumps(wall, indent=2) + "\n", encoding="utf-8")
    print(f"wall time per stage (s, this invocation): {wall}")
    print(f"results: {results['md']}  {results['csv']}  {results['png']}")
    return results


def main() -> None:
    import draccus

    run(draccus.parse(StudyConfig))


if __name__ == "__main__":
    main()
