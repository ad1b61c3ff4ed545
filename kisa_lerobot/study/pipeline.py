"""The policy study's stages, a to f, and ``run``, which strings them together.

Each stage writes under the study's output folder, records its config in ``stage_config.json``
beside its outputs and a ``.done`` marker last (``kisa_lerobot.study.stages``); a rerun skips
finished stages and refuses to mix configs:

  a. demos/labelled, demos/policy, eval_chains: Playtable demonstrations with ground truth — a
     labelled set (train + held-out val) for KISA, a larger set for the policies (disjoint episode
     seeds), and the list of 5-task evaluation chains;
  b. kisa: KISA trained on the labelled set (``kisa_lerobot.pipeline.training.run_training``);
  c. policy_data/{ground_truth,kisa,weak,kisa_lib,weak_lib}: state-only copies of the policy demos
     whose skill columns come from the oracle, KISA and the weak annotator, aligned to the instruction
     or from the whole library (``kisa_lerobot.study.policy_data``);
  d. policies/<method>/seed<k>: LCBC, LISA (vq), LISA+weak, LISA+KISA, LISA+GT (and the library-wide
     LISA+weak / LISA+KISA) with ``lerobot-train``;
  e. eval/<mode>/<method>/seed<k>: all on the same chains and env seeds, CALVIN protocol (5-chains),
     in each instruction mode: subtask (CALVIN's) and chain (the paper's general instruction);
  f. results: results.md (Table-4 style per mode, mean ± std over seeds), results.csv, results.png.

How the small presets train, and why (figures in docs/results.md): policies read state-only copies
of the demos (no cameras, no language rows) through LeRobot's map-style dataset, whose sampler draws
uniformly over every frame, with ``--policy.window_loading=memory``: the history windows come from the
state / action / skill columns loaded once into tensors (``kisa_lerobot.policy_common.windows``), not
from LeRobot's per-sample window queries; dropout 0, a cosine lr decay
from 6e-3 and a state-only history (with few demos a decision transformer that sees its past actions
copies them). On a CPU all runs of a stage go through one warm server
(``kisa_lerobot.study.warm_train``) that imports LeRobot and MiniLM once and forks a child per run
calling LeRobot's own ``lerobot_train.main()`` with the recorded argv. Every preset but the full one
uses Playtable's 8 articulated tasks: at a few hundred demos the policies complete only about half of
even these first subtasks, so all 34 would leave every method near zero.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import asdict
from pathlib import Path

from kisa_lerobot.study.backbones import Encoders
from kisa_lerobot.study.config import Resolved, StudyConfig, resolve
from kisa_lerobot.study.policy_data import needed_variants, stage_policy_data, variant_alignment
from kisa_lerobot.study.stages import Stage, run_stage


def demo_config(r: Resolved, name: str, out: Path, seed: int, train: int, test: int):
    from kisa_lerobot.encoders.embed import split_camera_key
    from kisa_lerobot.sim.playtable.dataset_layout import GRIPPER_KEY
    from kisa_lerobot.sim.playtable.demos import DemoConfig, balanced_shard_size

    return DemoConfig(
        output_dir=str(out),
        repo_id=f"local/playtable_{name}",
        train_episodes=train,
        test_episodes=test,
        min_tasks=r.min_tasks,
        max_tasks=r.max_tasks,
        task_set=r.task_set,
        perturb_actions=r.demo_perturb,
        partway_drawer=r.demo_partway_drawer,
        seed=seed,
        static_size=r.static_size,
        video_codec=r.demo_video_codec,
        gripper_camera=GRIPPER_KEY in split_camera_key(r.kisa_camera_key),
        shard_size=balanced_shard_size([train, test], max(1, r.demo_workers)),
        workers=r.demo_workers,
        contact_sheet=True,
        eval_num_chains=r.eval_chains,  # no demo reproduces one of the study's evaluation chains
        eval_seed=r.eval_seed,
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
        cfg = demo_config(r, name, d / "data", seed, train, test)
        conf = asdict(cfg)
        if not cfg.partway_drawer:  # its default: demos recorded before the option still resume
            del conf["partway_drawer"]
        res = run_stage(Stage(f"demos/{name}", d, conf), lambda cfg=cfg: _paths(generate_demos(cfg)))
        out.update({f"{name}_{k}": Path(v) for k, v in res.items()})
    return out


def _paths(d: dict) -> dict[str, str]:
    return {k: str(v) for k, v in d.items()}


def stage_chains(r: Resolved, root: Path) -> Path:
    from kisa_lerobot.sim.playtable.chain_files import save_chains
    from kisa_lerobot.sim.playtable.chains import sample_chains
    from kisa_lerobot.sim.playtable.tasks import task_set

    d = root / "eval_chains"
    conf = {"num_chains": r.eval_chains, "seed": r.eval_seed, "length": 5, "task_set": r.task_set}

    def work():
        chains = sample_chains(r.eval_chains, r.eval_seed, 5, tasks=task_set(r.task_set))
        path = save_chains(chains, d / "chains.json")
        return {"chains": str(path)}

    return Path(run_stage(Stage("eval_chains", d, conf), work)["chains"])


def kisa_train_config(r: Resolved, demos: dict[str, Path], out: Path, cache: Path):
    from kisa_lerobot.encoders.augment import AugmentConfig
    from kisa_lerobot.model.losses import library_wide_loss, paper_loss
    from kisa_lerobot.model.refiner import RefinerConfig
    from kisa_lerobot.pipeline.predict import PeakSearchConfig
    from kisa_lerobot.pipeline.training import LoopConfig, TrainConfig

    steps = r.kisa_steps
    loss = library_wide_loss()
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
        state_keys=None if r.kisa_state_keys == "none" else r.kisa_state_keys,
        loss=paper_loss(loss) if r.kisa_loss == "paper" else loss,
        peak_search=PeakSearchConfig(criterion=r.kisa_peak_criterion),
        # the offline refiner labels the paper's setting (no instruction); aligned to the instruction
        # the chain alignment places the segments, so none is trained unless a method labels from the
        # whole library
        refiner=RefinerConfig(enabled=uses_library_wide_kisa(r)),
        # the policy demos share one look: no augmented views (they would cost a second embedding
        # pass of the labelled demos inside the presets' budgets for no gain in that look)
        augment=AugmentConfig(views=0),
        loop=LoopConfig(
            steps=steps,
            batch_size=r.kisa_batch_size,
            lr=r.kisa_lr,
            lr_schedule=r.kisa_lr_schedule,
            seed=r.seed,
            val_every=max(1, steps // 10),
            patience=r.kisa_patience,
            save_every=max(1, steps // 2),
            progress=r.progress,
        ),
        device=r.device,
    )


def uses_library_wide_kisa(r: Resolved) -> bool:
    """Whether some method trains on KISA labels chosen from the whole library (the paper's setting)."""
    aligned = variant_alignment(r.align_to_task)
    return any(v.startswith("kisa") and not aligned[v] for v in needed_variants(r.methods))


def stage_kisa(r: Resolved, root: Path, demos: dict[str, Path], enc: Encoders) -> Path:
    """b. Train KISA on the labelled demos (validation = their held-out split)."""
    from kisa_lerobot.pipeline.checkpoint import CONFIG_FILE
    from kisa_lerobot.pipeline.training import run_training, summarize

    d = root / "kisa"
    ckpt = d / "checkpoint"
    cfg = kisa_train_config(r, demos, ckpt, root / "embedding_cache")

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


def stage_policies(
    r: Resolved,
    root: Path,
    data: dict[str, dict],
    methods: list[str] | None = None,
    extra_args: tuple[str, ...] = (),
    folder: str = "policies",
) -> dict[str, dict[int, Path]]:
    """d. Every (method, seed) with lerobot-train under ``root / folder``; finished runs are skipped.
    ``extra_args`` (more lerobot-train flags, e.g. ``--policy.*``) go to every run: the A/Bs of
    ``recipes/ab_lisa_vq.py``."""
    from kisa_lerobot.study.policy_training import METHODS, PolicyRun, train_runs, train_runs_warm

    methods = list(methods or r.methods)
    runs, stages, out = [], {}, {m: {} for m in methods}
    for m in methods:
        variant = data[METHODS[m][2]]
        for seed in range(r.policy_seeds):
            d = root / folder / m / f"seed{seed}"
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
                window_loading=r.policy_window_loading,
                action_history=r.policy_action_history,
                instruction_view=r.lisa_instruction_view,
                dropout=r.policy_dropout,
                lr_schedule=r.policy_lr_schedule,
                d_model=r.policy_d_model,
                subtask_instruction_prob=r.lisa_subtask_instruction_prob,
                skill_memory=r.lisa_skill_memory,
                completion_weight=r.lisa_completion_weight,
                ema=None if r.policy_ema == "none" else r.policy_ema,
                extra_args=list(extra_args),
            )
            conf = {"command": run.command()[1:]}
            stage = Stage(f"{folder}/{m}/seed{seed}", d, conf)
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


def stage_eval(
    r: Resolved, root: Path, chains_path: Path, ckpts: dict[str, dict[int, Path]], folder: str = "eval"
) -> dict:
    """e. Every checkpoint on the same chains and env seeds, in each instruction mode, one vector env
    per mode, under ``root / folder``: ``{mode: {method: {seed: result.json}}}``."""
    from kisa_lerobot.sim.playtable.chain_files import load_chains
    from kisa_lerobot.study.rollout import evaluate_checkpoint, make_rollout_env

    chains = load_chains(chains_path)
    files: dict[str, dict] = {}
    for mode in r.instruction_modes:
        todo, files[mode] = [], {m: {} for m in ckpts}
        for m, per_seed in ckpts.items():
            for seed, ckpt in per_seed.items():
                d = root / folder / mode / m / f"seed{seed}"
                conf = {
                    "checkpoint": str(ckpt),
                    "chains": str(chains_path),
                    "num_chains": len(chains),
                    "env_seed": r.eval_seed,
                    "instruction_mode": mode,
                }
                stage = Stage(f"{folder}/{mode}/{m}/seed{seed}", d, conf)
                files[mode][m][seed] = d / "result.json"
                if stage.is_done():
                    print(f"[skip] {stage.name}: done")
                else:
                    todo.append((stage, ckpt, files[mode][m][seed]))
        if not todo:
            continue
        vec = make_rollout_env(min(r.eval_envs, len(chains)), 5, mode)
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


MODE_TITLES = {
    "subtask": "CALVIN's protocol: each subtask's instruction in turn (subtask mode)",
    "chain": "The paper's general instruction: the whole chain's instruction once (chain mode)",
}


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def stage_results(r: Resolved, root: Path, files: dict, data: dict) -> dict[str, Path]:
    """f. Table-4-style markdown (one table per instruction mode), CSV and a bar plot, rebuilt whenever
    their inputs change."""
    from kisa_lerobot.study.policy_training import METHOD_LABELS
    from kisa_lerobot.study.results import bar_plot, markdown_table, summarise_methods, write_csv

    d = root / "results"
    conf = {
        "eval_files": {
            mode: {m: {str(s): [str(p), _sha256(p)] for s, p in v.items()} for m, v in per_mode.items()}
            for mode, per_mode in files.items()
        }
    }

    def work():
        library_wide_rows = any(m.endswith("_lib") for m in r.methods)
        labels = dict(METHOD_LABELS)
        if r.align_to_task:
            labels["lisa_weak"] = "LISA+weak (FT-, aligned)"
            if library_wide_rows:
                labels["lisa_kisa"] = "LISA+KISA (aligned)"
        groups = {mode: summarise_methods(per_mode, labels) for mode, per_mode in files.items()}
        quality = {k: v.get("quality") for k, v in data.items() if v.get("quality")}
        if data.get("kisa", {}).get("quality_instruction_only"):
            quality["instruction order + durations only, no vision"] = data["kisa"][
                "quality_instruction_only"
            ]
        notes = [
            f"preset `{r.preset}`: {r.policy_episodes} policy demos, {r.labelled_episodes} labelled demos for KISA, "
            f"{r.policy_steps} lerobot-train steps x batch {r.policy_batch_size}, {r.eval_chains} chains of 5, "
            f"env seed {r.eval_seed}; mean ± sample std over {r.policy_seeds} policy seed(s).",
            "Evaluation speaks held-out phrasings that no demo contains; no demo begins like an evaluation "
            "chain from its start state (docs/calvin_conformance.md).",
        ]
        aligned = variant_alignment(r.align_to_task)
        if any(aligned.get(v, False) for v in needed_variants(r.methods)):
            notes.append(
                "KISA and the weak annotator aligned to each demo's chain instruction (--align_to_task): "
                "the instruction names the segments and their order, the annotator places the boundaries."
            )
        if library_wide_rows:
            notes.append(
                "library-wide rows: the paper's setting, skills chosen from the whole library by the "
                "annotator alone (KISA through its offline refiner, the weak annotator from UVD keyframes)."
            )
        for k, v in data.items():
            offset = v.get("boundary_offset", {})
            if offset.get("offset") or "agreement" in offset:
                how = "calibrated on the labelled validation demos" if "agreement" in offset else "as given"
                notes.append(
                    f"`{k}` boundaries moved {offset['offset']:+d} frames ({how}, --kisa_boundary_offset)."
                )
        for k, q in quality.items():
            notes.append(
                f"annotation quality of `{k}` on the policy demos: F1@100 {q.get('f1_100', float('nan')):.3f}, "
                f"number error {q.get('number_error', float('nan')):.2f}, top-1 {q.get('top1', float('nan')):.3f}"
            )
        tables = [markdown_table(groups[mode], MODE_TITLES[mode]) for mode in groups]
        text = "## Playtable, CALVIN protocol (Table 4 style)\n\n" + "\n".join(tables)
        text += "\n" + "\n".join(f"- {n}" for n in notes) + "\n"
        d.mkdir(parents=True, exist_ok=True)
        (d / "results.md").write_text(text, encoding="utf-8")
        write_csv(groups, d / "results.csv")
        bar_plot(groups, d / "results.png")
        print(text)
        return {"md": str(d / "results.md"), "csv": str(d / "results.csv"), "png": str(d / "results.png")}

    return {k: Path(v) for k, v in run_stage(Stage("results", d, conf), work).items()}


def run(cfg: StudyConfig) -> dict[str, Path]:
    r = resolve(cfg)  # a bad flag fails before torch is imported
    import torch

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
    needed = needed_variants(r.methods)
    kisa = timed("kisa", stage_kisa, r, root, demos, enc) if needed & {"kisa", "kisa_lib"} else None
    data = timed("policy_data", stage_policy_data, r, root, demos, kisa, enc)
    ckpts = timed("policies", stage_policies, r, root, data)
    files = timed("eval", stage_eval, r, root, chains, ckpts)
    results = timed("results", stage_results, r, root, files, data)
    wall["total"] = round(time.time() - t0, 1)
    (root / "wall_times.json").write_text(json.dumps(wall, indent=2) + "\n", encoding="utf-8")
    print(f"wall time per stage (s, this invocation): {wall}")
    print(f"results: {results['md']}  {results['csv']}  {results['png']}")
    return results
