"""The offline refiner: a bidirectional module that reads the whole episode, its segmentation rule,
a toy it must solve and a causal model cannot, and kisa-train -> checkpoint -> kisa-annotate."""

import json

import numpy as np
import pytest
import torch

from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.model.refiner import RefinerConfig, RefinerRule, refined_segmentation
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule
from kisa_lerobot.pipeline.episodes import LabelledEpisode, sampled_segments


def test_bidirectional_module_reads_the_future_and_ignores_padding():
    torch.manual_seed(0)
    cfg = dict(input_dim=6, text_dim=5, num_layers=2, num_heads=2, width=16, dropout=0.0, motion=True)
    both = TemporalModule(TemporalConfig(**cfg, causal=False)).eval()
    causal = TemporalModule(TemporalConfig(**cfg)).eval()
    causal.load_state_dict(both.state_dict())  # the same weights: only the attention mask differs
    x = torch.randn(1, 12, 6)
    later = x.clone()
    later[0, 9:] += 1.0  # change the future of frame 4
    with torch.no_grad():
        assert not torch.allclose(both(x)[0, 4], both(later)[0, 4], atol=1e-4)
        assert torch.allclose(causal(x)[0, 4], causal(later)[0, 4], atol=1e-6)
        # right padding is hidden from every valid frame by the key padding mask
        padded = torch.cat([x, torch.randn(1, 5, 6) * 10], dim=1)
        mask = torch.zeros(1, 17, dtype=torch.bool)
        mask[0, 12:] = True
        assert torch.allclose(both(padded, mask)[0, :12], both(x)[0], atol=1e-5)
    with pytest.raises(ValueError, match="causal"):
        both.extend(None, torch.zeros(1, dtype=torch.long), torch.ones(1, dtype=torch.long), x[:, :1])


def test_refined_segmentation_places_peaks_and_lets_the_segment_vote():
    n, skills = 10, 3
    keyframe = np.full(n, 0.05)
    keyframe[[3, 6]] = [0.9, 0.35]  # one clear boundary, one below the floor of 0.5
    log_probs = np.log(np.full((n, skills), 0.2))
    log_probs[:4, 0] = np.log(0.6)
    log_probs[4:, 2] = np.log(0.6)
    log_probs[5, :] = np.log([0.1, 0.85, 0.05])  # one frame disagrees; its segment outvotes it
    seg = refined_segmentation(log_probs, keyframe, RefinerRule("peaks", height=0.5))
    assert seg.keyframes.tolist() == [3, 9] and seg.segment_skills.tolist() == [0, 2]
    low = refined_segmentation(log_probs, keyframe, RefinerRule("peaks", height=0.3))
    assert low.keyframes.tolist() == [3, 6, 9]
    keyframe[-1] = 0.99  # the last frame always closes the last segment, never twice
    assert refined_segmentation(log_probs, keyframe, RefinerRule("peaks")).keyframes.tolist() == [3, 9]
    # the "runs" rule reads the per-frame argmax (0 0 0 0 2 1 2 2 2 2): runs shorter than min_run
    # join the run before them, so frames 4 and 5 end up in the first segment
    runs = refined_segmentation(log_probs, keyframe, RefinerRule("runs", min_run=2))
    assert runs.keyframes.tolist() == [5, 9] and runs.segment_skills.tolist() == [0, 2]
    single = refined_segmentation(log_probs, keyframe, RefinerRule("runs", min_run=1))
    assert single.keyframes.tolist() == [3, 4, 5, 9] and single.segment_skills.tolist() == [0, 2, 1, 2]


def _mirror_toy(num, seed, dim=12):
    """Two families x two end states. A frame shows its family the whole segment; which of the
    family's two skills it is shows only in the segment's last quarter (a bulb that ends lit or not).
    Adjacent segments are of different families, so boundaries are visible."""
    g = torch.Generator().manual_seed(seed)
    basis, _ = torch.linalg.qr(torch.randn(dim, 4, generator=torch.Generator().manual_seed(5)))
    family, end_state = basis.T[:2], basis.T[2:]
    episodes = []
    for i in range(num):
        chunks, keyframes, skills, fam = [], [], [], int(torch.randint(2, (1,), generator=g))
        for _ in range(3):
            state = int(torch.randint(2, (1,), generator=g))
            n = int(torch.randint(12, 17, (1,), generator=g))
            x = family[fam].repeat(n, 1) + 0.05 * torch.randn(n, dim, generator=g)
            x[-n // 4 :] += (1 if state else -1) * end_state[fam]
            chunks.append(x)
            keyframes.append(sum(len(c) for c in chunks) - 1)
            skills.append(2 * fam + state)
            fam = 1 - fam
        emb = torch.cat(chunks)
        truth = EpisodeAnnotation.from_keyframes(i, len(emb), keyframes, skills, np.zeros(len(emb)))
        idx = np.arange(len(emb))
        episodes.append(LabelledEpisode(i, idx, emb, truth, sampled_segments(truth, idx)))
    return episodes


def test_refiner_names_skills_a_causal_probe_cannot():
    """Whether a segment is 'on' or 'off' is visible only at its end: the causal probe must guess on
    the frames before it, the refiner reads the end and labels the whole segment."""
    from kisa_lerobot.baselines.probe import ProbeConfig, SkillProbe
    from kisa_lerobot.metrics import aggregate
    from kisa_lerobot.pipeline.predict import prediction_metrics, to_native
    from kisa_lerobot.pipeline.refinement import fit_refiner

    train, val, test = _mirror_toy(48, 0), _mirror_toy(12, 1), _mirror_toy(16, 2)
    small = dict(num_layers=1, num_heads=2, width=32, dropout=0.0, lr=3e-3, batch_size=8)
    fitted = fit_refiner(
        train, val, 4, RefinerConfig(**small, steps=300, val_every=50, patience=0), progress=False
    )
    probe = SkillProbe(12, 4, ProbeConfig(**small, steps=300, patience=0))
    probe.fit(train, progress=False)

    def top1(preds):
        rows = [prediction_metrics(p, e.truth, True) for p, e in zip(preds, test, strict=True)]
        return aggregate(rows)["top1"]["mean"], aggregate(rows)["strict_f1_100"]["mean"]

    refined, refined_f1 = top1([fitted.segment(e) for e in test])
    causal, _ = top1([to_native(probe.predict(e), e.indices, e.length) for e in test])
    assert refined >= 0.9 and refined_f1 >= 0.5, (refined, refined_f1)
    assert causal <= refined - 0.15, (causal, refined)
    assert fitted.info["best_step"] > 0 and fitted.rule in RefinerConfig().rules()


def test_kisa_train_fits_the_refiner_and_annotate_uses_it(labelled, vision, text, tmp_path):
    from pipeline_helpers import small_train_config

    from kisa_lerobot.data import open_dataset, read_annotations
    from kisa_lerobot.pipeline.annotator import KisaAnnotator
    from kisa_lerobot.pipeline.checkpoint import REFINER_FILE, CheckpointError, load_checkpoint
    from kisa_lerobot.pipeline.episodes import load_labelled_episodes
    from kisa_lerobot.pipeline.refinement import FittedRefiner
    from kisa_lerobot.pipeline.training import run_training

    refiner = RefinerConfig(width=32, num_heads=2, num_layers=1, steps=30, val_every=10, batch_size=4)
    cfg = small_train_config(labelled[3], tmp_path / "ckpt", tmp_path / "cache", steps=20, refiner=refiner)
    assert run_training(cfg, vision, text).checkpoint.has_refiner
    ckpt = load_checkpoint(tmp_path / "ckpt")
    assert ckpt.has_refiner and RefinerRule(**ckpt.refiner["rule"]) in refiner.rules()
    assert ckpt.refiner["train"]["val_episodes"] == 2  # the rule was chosen on the validation split
    ds = open_dataset(None, root=labelled[3])

    refined_annotator = KisaAnnotator(ckpt, vision_encoder=vision)
    refined = dict(refined_annotator.annotate_episodes(ds, cache_dir=tmp_path / "cache", progress=False))
    peaks = dict(
        KisaAnnotator(ckpt, vision_encoder=vision, refine=False).annotate_episodes(
            ds, cache_dir=tmp_path / "cache", progress=False
        )
    )
    # the annotator's segments are the refiner's on the same inputs; refine=false keeps KISA's peaks
    fitted = FittedRefiner.from_checkpoint(ckpt)
    episodes = load_labelled_episodes(
        ds, read_annotations(ds), vision, cfg.camera_key, ckpt.sampling, None, None, False, None
    )
    for e in episodes:
        want, got = fitted.segment(e), refined[e.episode_index]
        assert got.keyframes.tolist() == want.keyframes.tolist()
        assert got.segment_skills.tolist() == want.segment_skills.tolist()
        assert peaks[e.episode_index].keyframes.tolist() == ckpt_peaks(ckpt, e).keyframes.tolist()

    out = refined_annotator.write_annotations(
        ds, {e: r.to_episode_annotation(e) for e, r in refined.items()}, tmp_path / "out"
    )
    provenance = json.loads((out / "meta" / "skills.json").read_text())["provenance"]
    assert provenance["parameters"]["refined"] is True

    (tmp_path / "ckpt" / REFINER_FILE).unlink()
    with pytest.raises(CheckpointError, match="refiner"):
        load_checkpoint(tmp_path / "ckpt")


def ckpt_peaks(ckpt, episode):
    """KISA's own inference (confidence peaks) of one episode, on its native frames."""
    from kisa_lerobot.pipeline.predict import segment_from_similarity, similarity_curves, to_native

    sim = similarity_curves(ckpt.build_module(), [episode], ckpt.text_embeddings)[0]
    return to_native(segment_from_similarity(sim, ckpt.peak), episode.indices, episode.length)


def test_state_windows_feed_long_range_state_change_without_padding_leaks():
    torch.manual_seed(0)
    cfg = TemporalConfig(
        input_dim=4,
        text_dim=3,
        num_layers=1,
        num_heads=2,
        width=16,
        dropout=0.0,
        motion=True,
        state_dim=2,
        causal=False,
        state_windows=[2, 5],
    )
    m = TemporalModule(cfg).eval()
    assert m.state_mlp[0].in_features == 2 * (1 + 1 + 2 * 2)  # state, its change, back / ahead per window
    state = torch.arange(10, dtype=torch.float32)[:, None].repeat(1, 2)
    back, ahead = m._state_windows(state[None], torch.tensor([10]))[2:]  # window 5
    assert back[0, :, 0].tolist() == [0, 1, 2, 3, 4, 5, 5, 5, 5, 5]
    assert ahead[0, :, 0].tolist() == [5, 5, 5, 5, 5, 4, 3, 2, 1, 0]  # clamped at the last frame
    x = torch.cat([torch.randn(1, 10, 4), state[None]], dim=-1)
    padded = torch.cat([x, torch.full((1, 3, 6), 100.0)], dim=1)
    mask = torch.zeros(1, 13, dtype=torch.bool)
    mask[0, 10:] = True
    with torch.no_grad():
        assert torch.allclose(m(padded, mask)[0, :10], m(x)[0], atol=1e-5)
    with pytest.raises(ValueError, match="causal=False"):
        TemporalConfig(input_dim=4, state_dim=2, state_windows=[3])
