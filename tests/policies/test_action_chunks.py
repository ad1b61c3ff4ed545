"""Action chunks, their execution at rollout, the binary gripper head and training-only state noise
(``--policy.chunk_size`` / ``n_action_steps`` / ``temporal_ensemble_coeff`` / ``binary_gripper`` /
``state_noise_std``; LISA's ``instruction_noise_std``), on LCBC and LISA."""

from __future__ import annotations

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.act.modeling_act import ACTTemporalEnsembler
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.collate import lerobot_collate_fn
from lerobot.utils.import_utils import register_third_party_plugins

from kisa_lerobot.policy_common.actions import ActionHead, ChunkExecutor, gripper_levels
from kisa_lerobot.policy_common.history import training_window
from kisa_lerobot.study.rollout import untrained_policy

REPO = "local/policy_annotated"


def _obs(step: int, b: int = 2, tasks=("open the drawer", "turn on the led")) -> dict:
    g = torch.Generator().manual_seed(step)
    return {
        "observation.state": torch.randn(b, 8, generator=g),
        "observation.environment_state": torch.randn(b, 24, generator=g),
        "task": list(tasks[:b]),
    }


def _memory_batch(kind: str, root, **kw):
    register_third_party_plugins()
    meta = LeRobotDatasetMetadata(REPO, root=root)
    cfg = PreTrainedConfig.get_choice_class(kind)(device="cpu", push_to_hub=False, context_length=4, **kw)
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    ds = LeRobotDataset(REPO, root=root, video_backend="pyav")
    ends = [int(e) - 1 for e in meta.episodes["dataset_to_index"]]
    idx = sorted({0, 5, *ends, *(e - 1 for e in ends)})  # the last frames: chunks reach past the episode
    return policy, pre, post, pre(lerobot_collate_fn([ds[i] for i in idx])), idx, ends


@pytest.mark.parametrize("kind", ["lcbc", "lisa"])
def test_each_state_is_trained_on_its_action_and_the_next_ones(kind, annotated_dataset_root):
    kw = {"skill_source": "annotations"} if kind == "lisa" else {}
    policy, _, _, batch, idx, ends = _memory_batch(kind, annotated_dataset_root, chunk_size=3, **kw)
    w = training_window(batch, policy.config)
    t = w.states.shape[1]
    assert batch["action"].shape[1] == t + 2 and w.targets.shape == (len(idx), t, 3, 7)
    for row, frame in enumerate(idx):
        for j in range(3):  # the last state's chunk: frames frame, frame + 1, frame + 2
            real = frame + j <= min(e for e in ends if e >= frame)
            assert bool(w.target_valid[row, -1, j]) == real
            if real:
                assert torch.equal(w.targets[row, -1, j], batch["action"][row, t - 1 + j])
    loss, _ = policy.forward(batch)
    assert torch.isfinite(loss)
    chunk = policy.eval().predict_action_chunk(_obs(0))
    assert chunk.shape == (2, 3, 7)


def test_queue_executes_a_chunk_in_order_and_restarts_on_a_new_instruction():
    policy = untrained_policy("lcbc", chunk_size=4, n_action_steps=3, dropout=0.0)
    twin = untrained_policy("lcbc", chunk_size=4, dropout=0.0)
    twin.load_state_dict(policy.state_dict())
    executed, planned = [], []
    for step in range(7):
        tasks = (
            ("open the drawer", "turn on the led") if step < 5 else ("open the drawer", "close the drawer")
        )
        obs = _obs(step, tasks=tasks)
        planned.append(twin.predict_action_chunk(obs))  # the chunk predicted at every step, same history
        executed.append(policy.select_action(obs))
        twin.history.actions[:, -1] = executed[-1]  # the twin's history holds what was executed
    for row in (0, 1):
        for step in range(7):
            restart = 5 if row == 1 and step >= 5 else 0  # row 1's instruction changes at step 5
            start = restart + (step - restart) // 3 * 3  # the step whose chunk is being executed
            expected = planned[start][row, step - start]
            assert torch.allclose(executed[step][row], expected, atol=1e-6), (row, step)


def test_temporal_ensemble_averages_the_chunks_predicted_for_each_step_as_act_does():
    """The executed action at step t is ACT's weighted mean of chunk_{t-j}[j] over the chunks that
    cover t: what training taught state t-j to predict for j frames later (weights exp(-coeff * i),
    i = 0 the oldest chunk), the same as LeRobot's ACTTemporalEnsembler on those chunks."""
    coeff, k = 0.3, 4
    kw = {"skill_source": "annotations", "num_skills": 3, "chunk_size": k}
    policy = untrained_policy("lisa", temporal_ensemble_coeff=coeff, **kw)
    twin = untrained_policy("lisa", **kw)
    twin.load_state_dict(policy.state_dict())
    reference = [ACTTemporalEnsembler(coeff, k) for _ in range(2)]
    chunks = []
    for step in range(9):
        obs = _obs(step)
        chunks.append(twin.predict_action_chunk(obs))
        action = policy.select_action(obs)
        twin.history.actions[:, -1] = action  # the twin's history holds what was executed, as the policy's
        for row in (0, 1):
            assert torch.allclose(action[row], reference[row].update(chunks[-1][row : row + 1])[0], atol=1e-5)
        if step >= k - 1:
            w = torch.exp(-coeff * torch.arange(k, dtype=torch.float32))
            covering = torch.stack([chunks[step - k + 1 + i][:, k - 1 - i] for i in range(k)], dim=1)
            by_hand = (w[None, :, None] * covering).sum(1) / w.sum()
            assert torch.allclose(action, by_hand, atol=1e-5)


def test_lisa_drops_a_queued_chunk_when_its_skill_changes():
    kw = {"skill_source": "annotations", "num_skills": 3, "horizon": 2, "chunk_size": 4, "n_action_steps": 4}
    policy = untrained_policy("lisa", **kw)
    skills = iter([0, 1])  # one decision every 2 steps: skill 0 at step 0, skill 1 at step 2
    policy.choose_skills = lambda tasks, states, valid, previous=None: torch.full((len(tasks),), next(skills))
    seen = []
    original = policy.executor.step
    policy.executor.step = lambda chunk: seen.append(chunk.clone()) or original(chunk)
    executed = [policy.select_action(_obs(step)) for step in range(4)]
    assert torch.allclose(executed[1], seen[0][:, 1])  # skill unchanged at step 1: the queue goes on
    assert torch.allclose(executed[2], seen[2][:, 0])  # step 2: a new skill, a new chunk
    assert torch.allclose(executed[3], seen[2][:, 1])


def test_executor_restarts_rows_independently():
    ex = ChunkExecutor(3, temporal_ensemble_coeff=0.0)
    a = torch.arange(2 * 3 * 1, dtype=torch.float32).reshape(2, 3, 1)
    first = ex.step(a)
    assert torch.equal(first, a[:, 0])
    ex.restart(torch.tensor([False, True]))
    b = a + 10
    second = ex.step(b)
    assert torch.allclose(second[0], (a[0, 1] + b[0, 0]) / 2)  # row 0 averages both chunks' predictions
    assert torch.equal(second[1], b[1, 0])  # row 1 starts afresh


def test_binary_gripper_is_a_logit_executed_as_the_datas_levels(annotated_dataset_root, tmp_path):
    policy, pre, post, batch, _, _ = _memory_batch("lcbc", annotated_dataset_root, binary_gripper=True)
    meta = LeRobotDatasetMetadata(REPO, root=annotated_dataset_root)
    levels = gripper_levels(meta.stats["action"], policy.config.normalization_min_std)
    assert torch.allclose(policy.action_head.gripper_levels, levels)
    loss, _ = policy.forward(batch)
    assert torch.isfinite(loss)
    policy.eval()
    raw = post(policy.select_action(pre(_obs(3))))
    assert set(raw[:, -1].tolist()) <= {-1.0, 1.0}  # the dataset's closed / open values, exactly
    policy.save_pretrained(tmp_path / "ckpt")
    reloaded = type(policy).from_pretrained(tmp_path / "ckpt")
    assert torch.equal(reloaded.action_head.gripper_levels, policy.action_head.gripper_levels)

    head = ActionHead(policy.config)
    pred = torch.zeros(1, 1, 1, 7)
    pred[..., -1] = 2.0  # a confident "open"
    target = torch.zeros(1, 1, 1, 7)
    target[..., -1] = 1.0
    mask = torch.ones(1, 1, 1, dtype=torch.bool)
    bce = torch.nn.functional.softplus(torch.tensor(-2.0)) / 7  # BCE of logit 2 on "open", over 7 dims
    assert torch.allclose(head.loss(pred, target, mask), bce.reshape(1), atol=1e-6)
    assert head.decode(pred)[..., -1].item() == 1.0


def test_gripper_levels_need_two_values():
    with pytest.raises(ValueError, match="binary_gripper"):
        gripper_levels({"mean": [0.5], "std": [0.0], "min": [0.5], "max": [0.5]})


@pytest.mark.parametrize("kind", ["lcbc", "lisa"])
def test_state_noise_only_in_training(kind, annotated_dataset_root):
    kw = {"skill_source": "annotations"} if kind == "lisa" else {}
    policy, _, _, batch, _, _ = _memory_batch(
        kind, annotated_dataset_root, dropout=0.0, state_noise_std=0.5, **kw
    )
    policy.train()
    a, b = policy.forward(batch)[0], policy.forward(batch)[0]
    assert not torch.equal(a, b)  # a fresh draw of noise per step
    policy.eval()
    a, b = policy.forward(batch)[0], policy.forward(batch)[0]
    assert torch.equal(a, b)
    quiet = untrained_policy(
        kind, dropout=0.0, **({"skill_source": "annotations", "num_skills": 3} if kind == "lisa" else {})
    )
    noisy = untrained_policy(
        kind,
        dropout=0.0,
        state_noise_std=0.5,
        **({"skill_source": "annotations", "num_skills": 3} if kind == "lisa" else {}),
    )
    noisy.load_state_dict(quiet.state_dict())
    for step in range(3):  # rollout never adds noise
        assert torch.equal(quiet.select_action(_obs(step)), noisy.select_action(_obs(step)))


def test_instruction_noise_only_in_training(annotated_dataset_root):
    """LISA's skill predictor reads noisy instruction embeddings in training and clean ones otherwise;
    without the noise (and without the subtask view's random draw) two training passes are equal."""
    kw = {"skill_source": "annotations", "dropout": 0.0, "subtask_instruction_prob": 0.0}
    for std, differ in ((0.0, False), (0.5, True)):
        policy, _, _, batch, _, _ = _memory_batch(
            "lisa", annotated_dataset_root, instruction_noise_std=std, **kw
        )
        policy.train()
        (a, ia), (b, ib) = policy.forward(batch), policy.forward(batch)
        assert (not torch.equal(a, b)) == differ and (ia["skill_ce"] != ib["skill_ce"]) == differ
        assert ia["bc_loss"] == ib["bc_loss"]  # the low level reads no instruction noise
        policy.eval()
        assert torch.equal(policy.forward(batch)[0], policy.forward(batch)[0])
    quiet = untrained_policy("lisa", dropout=0.0, skill_source="annotations", num_skills=3)
    noisy = untrained_policy(
        "lisa", dropout=0.0, skill_source="annotations", num_skills=3, instruction_noise_std=0.5
    )
    noisy.load_state_dict(quiet.state_dict())
    for step in range(3):  # rollout never adds noise
        assert torch.equal(quiet.select_action(_obs(step)), noisy.select_action(_obs(step)))
    with pytest.raises(ValueError, match="instruction_noise_std"):
        untrained_policy("lisa", skill_source="annotations", num_skills=3, instruction_noise_std=-0.1)


def test_chunk_settings_are_checked():
    with pytest.raises(ValueError, match="n_action_steps"):
        untrained_policy("lcbc", chunk_size=2, n_action_steps=3)
    with pytest.raises(ValueError, match="temporal_ensemble_coeff"):
        untrained_policy("lcbc", chunk_size=4, n_action_steps=2, temporal_ensemble_coeff=0.01)
