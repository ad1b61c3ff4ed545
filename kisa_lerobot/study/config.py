"""The policy study's configuration: one base config, presets as small sets of overrides of it.

``BASE`` holds every count and setting the stages read; it is the ``quick`` preset, the README's
main job. A preset (``PRESETS``) names only what it changes. On the command line (``StudyConfig``,
parsed by draccus) every such field defaults to ``None``, meaning "the preset's value", so any of them
can be overridden (``--preset ci --policy_steps=5``). ``resolve`` applies base, preset and flags in that
order and checks the result before any stage runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from kisa_lerobot.cli import ConfigError

ALL_METHODS = ["lcbc", "lisa", "lisa_weak", "lisa_kisa", "lisa_gt", "lisa_weak_lib", "lisa_kisa_lib"]
SMALL_METHODS = ALL_METHODS[:5]  # quick / ci: the annotators in one setting (align_to_task)
# standard: the methods the paper's Table 4 compares (annotators from the whole skill library) and the
# oracle; the aligned pair stays reachable with --methods
PAPER_METHODS = ["lcbc", "lisa", "lisa_gt", "lisa_weak_lib", "lisa_kisa_lib"]
INSTRUCTION_MODES = ("subtask", "chain")  # CALVIN's protocol first: the study's headline mode
KISA_LOSSES = ("library_wide", "paper")  # kisa-train's default loss, or the paper's

BASE: dict[str, Any] = dict(
    methods=SMALL_METHODS,
    instruction_modes=list(INSTRUCTION_MODES),
    labelled_episodes=48,
    labelled_val_episodes=12,
    policy_episodes=100,
    min_tasks=2,
    max_tasks=5,
    task_set="articulated",
    demo_perturb=0.0,
    demo_partway_drawer=0.0,
    demo_video_codec="libsvtav1",
    static_size=64,
    demo_workers=2,
    # kisa-train's defaults (the best measured library-wide annotator), at the quick budget
    kisa_steps=400,
    kisa_patience=3,
    kisa_lr=1e-3,
    kisa_lr_schedule="constant",
    kisa_peak_criterion="f1",
    kisa_batch_size=16,
    kisa_width=128,
    kisa_layers=2,
    kisa_heads=4,
    kisa_image_size=64,
    kisa_num_frames=50,
    kisa_motion=True,
    kisa_camera_key="observation.images.static+observation.images.gripper",
    kisa_state_keys="observation.state",
    kisa_loss="library_wide",
    align_to_task=True,
    kisa_boundary_offset="0",
    weak_ft_steps=300,
    # one seed at ~14 epochs of the 100 demos rather than three at ~5: the training budget is what caps
    # the policies (docs/results.md, issue 31), and 15 minutes on 2 cores buy one seed's worth
    policy_seeds=1,
    policy_steps=2400,
    policy_batch_size=128,
    policy_d_model=64,
    # twice the lr the presets had: the low level then learns the LED press on every seed (docs/results.md)
    policy_lr=6e-3,
    skill_predictor_lr=1e-3,
    policy_window_loading="memory",
    policy_dropout=0.0,
    policy_ema="none",
    policy_lr_schedule="cosine",
    policy_action_history=False,
    lisa_instruction_view="clauses",
    lisa_subtask_instruction_prob=None,  # the policy's default
    # the skill predictor of the LISA variants on annotations also reads its previous decision's skill:
    # what keeps it on the due clause of a chain instruction (docs/results.md, issue 31)
    lisa_skill_memory=True,
    lisa_completion_weight=0.0,
    train_jobs=2,
    train_num_workers=1,
    # two rounds of 8 batched environments: one policy forward serves every slot, so 8 slots evaluate
    # more chains in the same time than 2 (the results do not depend on the number of slots)
    eval_chains=16,
    eval_envs=8,
)

PRESETS: dict[str, dict[str, Any]] = {
    # the test: every stage runs once, at counts that only check the plumbing
    "ci": dict(
        labelled_episodes=3,
        labelled_val_episodes=1,
        policy_episodes=3,
        max_tasks=3,
        demo_workers=1,
        kisa_steps=8,
        kisa_patience=0,
        kisa_lr=3e-3,
        kisa_batch_size=4,
        kisa_camera_key="observation.images.static",  # no gripper camera to render: a quick test
        kisa_width=32,
        kisa_layers=1,
        kisa_heads=2,
        kisa_num_frames=30,
        weak_ft_steps=20,
        policy_seeds=1,
        policy_steps=2,
        policy_batch_size=8,
        policy_lr=1e-3,
        eval_chains=2,
        eval_envs=2,
    ),
    "quick": {},
    # the quick preset's settings at the counts that separate the methods on 2 cores; the training
    # budget goes to the paper's comparison (library-wide annotators) and the oracle rather than to the
    # aligned pair as well: more steps is what lifts every policy (the 8000-step A/B in docs/results.md,
    # issue 31), and 8000 fits the preset's budget with the five methods
    "standard": dict(
        methods=PAPER_METHODS,
        labelled_episodes=300,  # what library-wide KISA gains most from (docs/results.md)
        labelled_val_episodes=40,
        policy_episodes=200,
        kisa_steps=1200,
        policy_seeds=3,
        policy_steps=8000,
        # every demo's drawer starts part-way, where a policy's previous drawer task leaves it in the
        # evaluation's chains: LISA+GT's drawer from part-way and its subtask-mode row rise with the
        # share at 3 seeds; at the quick preset's 100 demos its LISA+GT fell with it (docs/results.md)
        demo_partway_drawer=1.0,
        eval_chains=100,
    ),
    # paper-like counts and the paper's training settings (GPU if present)
    "full": dict(
        labelled_episodes=200,
        labelled_val_episodes=40,
        policy_episodes=1000,
        max_tasks=10,
        task_set="all",
        static_size=128,
        kisa_steps=2000,
        kisa_patience=0,
        kisa_lr=1e-4,
        kisa_batch_size=32,
        kisa_width=256,
        kisa_image_size=112,
        kisa_num_frames=100,
        kisa_motion=False,
        kisa_camera_key="observation.images.static",
        kisa_state_keys="none",
        kisa_loss="paper",
        weak_ft_steps=2000,
        policy_seeds=3,
        policy_steps=20000,
        policy_batch_size=128,
        policy_d_model=128,
        policy_lr=1e-4,
        skill_predictor_lr=1e-5,
        policy_dropout=0.1,
        policy_lr_schedule="constant",
        policy_action_history=True,
        lisa_instruction_view="tokens",
        lisa_subtask_instruction_prob=0.0,
        lisa_skill_memory=False,
        methods=ALL_METHODS,
        train_jobs=1,
        train_num_workers=4,
        eval_chains=1000,
    ),
}


@dataclass
class StudyConfig:
    preset: str = "quick"
    """ci (the test), quick (the README's main job, one policy seed, about a quarter of an hour on 2
    cores), standard (counts that separate the methods, 3 seeds, about two hours on 2 cores;
    the paper's library-wide annotators and the oracle) or full (paper-like counts)."""
    output_dir: str | None = None
    """Default: outputs/lisa_kisa_study/<preset>."""
    seed: int = 0
    """Base seed: demos, KISA, the weak annotator; policy seeds are 0..policy_seeds-1."""
    methods: list[str] = field(default_factory=list)
    """What is trained and evaluated (empty: the preset's): lcbc, lisa (VQ skill discovery),
    lisa_weak / lisa_kisa (annotations, aligned to the instruction unless --align_to_task=false),
    lisa_gt (the oracle's annotations), lisa_weak_lib / lisa_kisa_lib (annotations from the whole
    skill library, the paper's setting, whatever --align_to_task says; standard and full)."""
    instruction_modes: list[str] = field(default_factory=list)
    """How evaluation instructs the policies; every checkpoint is evaluated in each mode, side by side:
    subtask (CALVIN's protocol: each subtask's instruction in turn, the policy reset at each) and chain
    (the whole chain's instruction once: the paper's "general instruction", as the demos are labelled).
    Both in the held-out phrasings no demo contains. Empty: the preset's (both, in every preset)."""
    eval_seed: int = 1000
    device: str = "auto"
    """auto = CUDA when available (KISA and lerobot-train), else CPU; evaluation runs on CPU."""
    torch_threads: int = 2
    progress: bool = True
    # --- counts and settings; None = the preset's value (BASE, then PRESETS[preset])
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
    demo_partway_drawer: float | None = None
    """The share of demos whose drawer starts part-way (DemoConfig.partway_drawer; the standard
    preset: all of them), where a policy's previous drawer task leaves it in the evaluation's chains;
    the experts drive to the stop, so without it part-way starts are rare in the demos."""
    demo_video_codec: str | None = None
    """The demos' camera codec (DemoConfig.video_codec): "libsvtav1" (LeRobot's default) or "h264"."""
    static_size: int | None = None
    demo_workers: int | None = None
    kisa_steps: int | None = None
    kisa_patience: int | None = None
    """KISA's early stopping (kisa-train --loop.patience; validated 10 times per run): the quick preset
    stops after 3 evaluations without a better validation score; 0 = all kisa_steps (ci, full)."""
    kisa_loss: str | None = None
    """'library_wide' (kisa-train's default loss: wrong-skill negatives, monotonic weight 1; the small
    presets) or 'paper' (+ history and reversal negatives, weight 0.1; the full preset)."""
    kisa_state_keys: str | None = None
    """The robot-state features KISA reads beside the cameras (kisa-train --state_keys); 'none' = vision
    only (the full preset, as in the paper)."""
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
    --motion; on in the small presets, off in the full one, as in the paper)."""
    kisa_camera_key: str | None = None
    """The camera(s) KISA and the weak annotator watch; several joined with '+', e.g.
    "observation.images.static+observation.images.gripper" (the quick preset; the demos then also
    render the gripper camera); the full preset, as the paper, watches the static camera."""
    align_to_task: bool | None = None
    """KISA and the weak annotator label each policy demo's segments with the skills its chain
    instruction names, in order, and only place the boundaries (kisa-annotate --align_to_task; every
    preset). False: the paper's setting, skills chosen from the whole library by the confidence peaks.
    results.md also reports an instruction-only reference (the same alignment with no similarities,
    segment lengths from the labelled demos' durations alone)."""
    kisa_boundary_offset: str | None = None
    """Frames every boundary of KISA's labels on the policy demos moves (later if positive), or
    "calibrated": the offset, within one sampling stride either way, whose labels agree best frame by
    frame with the oracle's on the labelled validation demos (KISA's keyframes land on sampled frames
    and tend to come early; kisa_lerobot/pipeline/boundary_offset.py)."""
    weak_ft_steps: int | None = None
    policy_seeds: int | None = None
    policy_steps: int | None = None
    policy_batch_size: int | None = None
    policy_d_model: int | None = None
    """Transformer width of LCBC and both LISA levels (--policy.d_model; the paper's 128 in the full
    preset). The step's cost is its matrix products, which grow with the square of the width, so a
    narrower model sees more samples in the same wall time."""
    policy_lr: float | None = None
    """LCBC / LISA low-level Adam lr (paper 1e-4; the small presets use 6e-3, decayed, to learn in few steps)."""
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
    lisa_subtask_instruction_prob: float | None = None
    """--policy.subtask_instruction_prob of the LISA variants trained on annotations: the share of skill-
    predictor samples that read only their subtask's clause (None: the policy's default; the full
    preset, as the paper, 0: the chain instruction only)."""
    lisa_skill_memory: bool | None = None
    """--policy.skill_memory of the LISA variants trained on annotations: their skill predictor also reads
    the skill its previous decision chose (the full preset, as the paper: off)."""
    lisa_completion_weight: float | None = None
    """--policy.completion_weight of the LISA variants trained on annotations: extra weight of the
    samples in the last frames of each annotated segment (those that finish a subtask); 0 = none."""
    policy_window_loading: str | None = None
    """--policy.window_loading of every run: 'memory' (every preset: the history windows gathered from
    the policy data's columns held in memory; lerobot-train's own sampler shuffles uniformly over every
    frame) or 'delta_timestamps' (LeRobot's dataset assembles each sample's window)."""
    policy_dropout: float | None = None
    """Transformer dropout of LCBC and LISA (the full preset: the paper's 0.1). The small presets use 0,
    which their short runs fit better."""
    policy_ema: str | None = None
    """An exponential moving average of the policy weights kept by lerobot-train (--ema.type, LeRobot
    >= 0.7: "warmup", the Diffusion Policy schedule, "constant" or "power"), whose averaged weights are
    the ones evaluated; "none": the last weights."""
    train_jobs: int | None = None
    train_num_workers: int | None = None
    eval_chains: int | None = None
    eval_envs: int | None = None


@dataclass(frozen=True)
class Resolved:
    """The config with base, preset and flags applied: every field set (``values`` by name)."""

    values: dict[str, Any]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.values[name]
        except KeyError as e:
            raise AttributeError(name) from e


def resolve(cfg: StudyConfig) -> Resolved:
    if cfg.preset not in PRESETS:
        raise ConfigError(f"--preset must be one of {sorted(PRESETS)}, got {cfg.preset!r}.")
    preset = {**BASE, **PRESETS[cfg.preset]}
    values = {f.name: getattr(cfg, f.name) for f in fields(cfg)}
    for k, v in preset.items():
        if values[k] is None or (isinstance(v, list) and not values[k]):
            values[k] = list(v) if isinstance(v, list) else v
    methods, modes = values["methods"], values["instruction_modes"]
    unknown = [m for m in methods if m not in ALL_METHODS]
    if unknown or not methods or len(set(methods)) != len(methods):
        raise ConfigError(f"--methods must be distinct values of {ALL_METHODS}, got {methods}.")
    if not values["align_to_task"]:
        twins = [m for m in methods if m.endswith("_lib") and m.removesuffix("_lib") in methods]
        if twins:
            raise ConfigError(
                f"--methods {twins} repeat {[m.removesuffix('_lib') for m in twins]}: with "
                "--align_to_task=false both annotate from the whole library; drop one of each pair."
            )
    if not modes or any(m not in INSTRUCTION_MODES for m in modes) or len(set(modes)) != len(modes):
        raise ConfigError(
            f"--instruction_modes must be distinct values of {list(INSTRUCTION_MODES)}, got {modes}."
        )
    values["output_dir"] = str(Path(cfg.output_dir or f"outputs/lisa_kisa_study/{cfg.preset}").resolve())
    from kisa_lerobot.sim.playtable.tasks import task_set

    task_set(values["task_set"])  # an unknown --task_set fails before any stage runs
    if values["kisa_loss"] not in KISA_LOSSES:
        raise ConfigError(f"--kisa_loss must be one of {list(KISA_LOSSES)}, got {values['kisa_loss']!r}.")
    offset = values["kisa_boundary_offset"]
    if offset != "calibrated" and not offset.lstrip("-").isdigit():
        raise ConfigError(
            f"--kisa_boundary_offset must be a whole number of frames or 'calibrated', got {offset!r}."
        )
    if offset == "calibrated" and values["labelled_val_episodes"] < 1:
        raise ConfigError(
            "--kisa_boundary_offset=calibrated is chosen on the labelled validation demos: set "
            "--labelled_val_episodes to at least 1, or give the offset in frames."
        )
    if values["policy_ema"] != "none":
        from kisa_lerobot.lerobot_compat import LEROBOT_VERSION, ema_choices

        if values["policy_ema"] not in ema_choices():
            raise ConfigError(
                f"--policy_ema must be 'none' or one of LeRobot {LEROBOT_VERSION}'s --ema.type choices "
                f"{list(ema_choices())}, got {values['policy_ema']!r}."
            )
    if values["device"] == "auto":
        import torch

        values["device"] = "cuda" if torch.cuda.is_available() else "cpu"
    return Resolved(values)
