"""The policies as LeRobot plugins, through LeRobot's own machinery on a real annotated dataset.

- LISA (annotations): ``lerobot-train`` as a subprocess (plugin discovery with no extra flag),
  then ``--resume`` of that run, then reload with ``LISAPolicy.from_pretrained`` and LeRobot's
  ``make_pre_post_processors(pretrained_path=...)``: the skill column reaches ``forward`` and the
  number of skills survived.
- LCBC: discovered in-process with ``register_third_party_plugins`` and built with LeRobot's
  ``make_policy`` / ``make_pre_post_processors`` (one subprocess is enough to prove the entry point).
- Rollout: ``select_action`` on raw env-like observations after the reloaded preprocessor.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.collate import lerobot_collate_fn
from lerobot.utils.import_utils import register_third_party_plugins

from kisa_lerobot.data.columns import SKILL_INDEX
from kisa_lerobot.data.scores import PROGRESS_SIGNAL
from kisa_lerobot.lerobot_compat import SCORES_AVAILABLE, TRACKING_OFF
from kisa_lerobot.policy_common.annotations import AnnotationColumnsMissingError

LEROBOT_TRAIN = Path(sys.executable).parent / "lerobot-train"
ANNOTATED_REPO = "local/policy_annotated"


def _train(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    proc = subprocess.run(
        [str(LEROBOT_TRAIN), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    return proc


def _loader(root: Path, repo_id: str, cfg: PreTrainedConfig, batch_size: int = 8) -> dict:
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    ds = LeRobotDataset(
        repo_id, root=root, delta_timestamps=resolve_delta_timestamps(cfg, meta), video_backend="pyav"
    )
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=batch_size,
        shuffle=True,
        generator=torch.Generator().manual_seed(0),
        collate_fn=lerobot_collate_fn,
    )
    return iter(loader)


def _env_observation(batch_size: int, task: str, step: int) -> dict:
    """What a Playtable vector env yields after LeRobot's preprocess_observation: unnormalised tensors + task."""
    g = torch.Generator().manual_seed(step)
    return {
        "observation.state": torch.randn(batch_size, 8, generator=g) * 0.1,
        "observation.environment_state": torch.randn(batch_size, 24, generator=g),
        "task": [task] * batch_size,
    }


@pytest.fixture(scope="module")
def lisa_run(annotated_dataset_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lisa_train") / "run"
    common = ["--num_workers=0", *TRACKING_OFF, "--log_freq=1"]
    _train(
        [
            "--policy.type=lisa",
            "--policy.skill_source=annotations",
            f"--dataset.repo_id={ANNOTATED_REPO}",
            f"--dataset.root={annotated_dataset_root}",
            "--steps=3",
            "--save_freq=3",
            "--batch_size=4",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            "--policy.lr_schedule=cosine",
            "--policy.lr_final_ratio=0.1",
            f"--output_dir={out}",
            *common,
        ],
        cwd=out.parent,
    )
    resumed = _train(
        [
            f"--config_path={out}/checkpoints/last/pretrained_model/train_config.json",
            "--resume=true",
            "--steps=5",
            *common,
        ],
        cwd=out.parent,
    )
    assert "step:5" in resumed.stdout + resumed.stderr
    return out


def test_lisa_lerobot_train_resume_reload(lisa_run, annotated_dataset_root):
    ckpt = lisa_run / "checkpoints" / "last" / "pretrained_model"
    assert (lisa_run / "checkpoints" / "000005").is_dir() and ckpt.resolve().name == "pretrained_model"
    saved = json.loads((ckpt / "config.json").read_text())
    assert saved["type"] == "lisa" and saved["skill_source"] == "annotations"
    assert saved["num_skills"] == 3 and saved["skill_names"] == [
        "open_drawer",
        "push_red_left",
        "turn_on_led",
    ]
    groups = json.loads(
        (lisa_run / "checkpoints" / "000005" / "training_state" / "optimizer_param_groups.json").read_text()
    )
    assert [g["initial_lr"] for g in groups] == [6e-3, 1e-3]  # policy lr, skill-predictor lr (defaults)
    # --policy.lr_schedule=cosine, resumed with --steps=5: both groups decayed to 0.1x at step 5
    assert [g["lr"] for g in groups] == pytest.approx([6e-4, 1e-4])

    from lerobot_policy_lisa import LISAPolicy

    policy = LISAPolicy.from_pretrained(ckpt)
    assert policy.config.num_skills == 3 and policy.skill_embedding.num_embeddings == 4
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))  # LeRobot's reload path

    raw = next(_loader(annotated_dataset_root, ANNOTATED_REPO, policy.config))
    batch = pre(dict(raw))
    skills = batch[SKILL_INDEX]
    assert skills.shape == (8, len(policy.config.window_offsets))
    assert torch.equal(skills[:, -1], raw[SKILL_INDEX].reshape(-1))  # the dataset's own column, current frame
    valid = ~batch["observation.state_is_pad"]
    assert (skills[valid] >= 0).all()

    torch.manual_seed(0)
    with torch.no_grad():
        loss_true, info = policy.forward(batch)
        wrong = dict(batch, **{SKILL_INDEX: (skills + 1) % 3})
        loss_wrong, _ = policy.forward(wrong)
    assert torch.isfinite(loss_true) and abs(float(loss_true) - float(loss_wrong)) > 1e-4
    assert 0.0 <= info["skill_accuracy"] <= 1.0
    with pytest.raises(KeyError, match=SKILL_INDEX):
        policy.forward({k: v for k, v in batch.items() if k != SKILL_INDEX})

    # rollout: raw observations -> reloaded preprocessor -> select_action -> postprocessor
    policy.reset()
    chosen = []
    for step in range(12):
        obs = pre(_env_observation(3, "open the drawer, then turn on the led", step))
        action = post(policy.select_action(obs))
        assert action.shape == (3, 7) and torch.isfinite(action).all()
        chosen.append(policy.current_skills.clone())
    # a new skill is chosen only at steps 0 and H=10 (the skill is held in between)
    assert all(torch.equal(chosen[i], chosen[0]) for i in range(10))


def test_lisa_finetune_on_another_annotated_dataset_uses_its_skills(lisa_run, relabelled_dataset_root):
    """Fine-tuning (``--policy.path``) reloads the old preprocessor, whose table is the old dataset's:
    the policy, bound to the new dataset, must train on the new dataset's skills."""
    from lerobot_policy_lisa import LISAPolicy

    ckpt = lisa_run / "checkpoints" / "last" / "pretrained_model"
    meta = LeRobotDatasetMetadata("local/policy_relabelled", root=relabelled_dataset_root)
    policy = LISAPolicy.from_pretrained(ckpt, dataset_meta=meta)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    raw = next(_loader(relabelled_dataset_root, "local/policy_relabelled", policy.config))
    batch = pre(dict(raw))
    old = batch[SKILL_INDEX]
    new = policy.annotated_skills(batch, len(policy.config.window_offsets))
    assert torch.equal(new[:, -1], raw[SKILL_INDEX].reshape(-1))
    valid = ~batch["observation.state_is_pad"]
    assert torch.equal(new[valid], (old[valid] + 1) % 3)


def test_lisa_annotations_mode_needs_the_column(raw_dataset_root):
    register_third_party_plugins()
    cfg = PreTrainedConfig.get_choice_class("lisa")(
        skill_source="annotations", device="cpu", push_to_hub=False
    )
    meta = LeRobotDatasetMetadata("local/policy_raw", root=raw_dataset_root)
    with pytest.raises(AnnotationColumnsMissingError, match=r"skill_index.*kisa-annotate"):
        make_policy(cfg, ds_meta=meta)


def test_lcbc_discovered_trains_saves_reloads_and_acts(annotated_dataset_root, tmp_path):
    torch.manual_seed(0)
    register_third_party_plugins()  # what lerobot-train / lerobot-eval do at start-up
    assert "lcbc" in PreTrainedConfig.get_known_choices()
    cfg = PreTrainedConfig.get_choice_class("lcbc")(device="cpu", push_to_hub=False)
    meta = LeRobotDatasetMetadata(ANNOTATED_REPO, root=annotated_dataset_root)
    policy = make_policy(cfg, ds_meta=meta)
    assert type(policy).__name__ == "LCBCPolicy"
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    opt = cfg.get_optimizer_preset().build(policy.get_optim_params())
    batches = _loader(annotated_dataset_root, ANNOTATED_REPO, cfg, batch_size=16)
    fixed = pre(dict(next(batches)))
    policy.eval()
    with torch.no_grad():
        before = float(policy.forward(fixed)[0])
    policy.train()
    for _ in range(25):
        try:
            raw = next(batches)
        except StopIteration:
            batches = _loader(annotated_dataset_root, ANNOTATED_REPO, cfg, batch_size=16)
            raw = next(batches)
        loss, _ = policy.forward(pre(dict(raw)))
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
    with torch.no_grad():
        after = float(policy.forward(fixed)[0])
    assert after < 0.7 * before, (before, after)

    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    from lerobot_policy_lcbc import LCBCPolicy

    reloaded = LCBCPolicy.from_pretrained(tmp_path)
    pre2, post2 = make_pre_post_processors(reloaded.config, pretrained_path=str(tmp_path))
    raw = next(_loader(annotated_dataset_root, ANNOTATED_REPO, cfg, batch_size=16))
    with torch.no_grad():
        assert torch.allclose(
            policy.forward(pre(dict(raw)))[0], reloaded.forward(pre2(dict(raw)))[0], atol=1e-6
        )

    reloaded.reset()
    for step in range(3):
        obs = pre2(_env_observation(2, "open the drawer", step))
        action = post2(reloaded.select_action(obs))
        assert action.shape == (2, 7) and torch.isfinite(action).all()
    assert int(reloaded.history.valid.sum()) == 2 * 3


@pytest.mark.skipif(not SCORES_AVAILABLE, reason="LeRobot 0.6 has no scores / sample weighting")
def test_lerobot_train_weights_samples_by_the_kisa_score(annotated_dataset_root, tmp_path):
    """LeRobot's RA-BC sample weighting reads the annotated copy's ``scores/kisa.parquet``: a chunked
    LISA trains a few steps with each sample weighted by its chunk's summed annotation confidence."""
    out = tmp_path / "weighted"
    run = _train(
        [
            "--policy.type=lisa",
            "--policy.skill_source=annotations",
            "--policy.chunk_size=4",
            f"--dataset.repo_id={ANNOTATED_REPO}",
            f"--dataset.root={annotated_dataset_root}",
            "--sample_weighting.score_name=kisa",
            f"--sample_weighting.signal_name={PROGRESS_SIGNAL}",
            "--sample_weighting.kappa=4.0",  # about the chunk: each sample weighted by its confidence
            "--steps=3",
            "--batch_size=4",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            f"--output_dir={out}",
            "--num_workers=0",
            *TRACKING_OFF,
            "--log_freq=1",
        ],
        cwd=tmp_path,
    )
    log = run.stdout + run.stderr
    assert "step:3" in log and "sample_weight_mean_weight" in log
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
