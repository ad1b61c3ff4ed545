"""``KisaAnnotator``: the paper's quick-usage shape on top of a checkpoint.

    annotator = KisaAnnotator.from_pretrained("outputs/kisa/checkpoint")
    result = annotator.annotate_video(frames_uint8, annotator.library)   # keyframes, skills, confidence
    annotator.annotate_dataset(dataset, "outputs/annotated")              # a new LeRobot dataset

Per episode: sample frames as in training -> frozen vision encoder -> ONE causal forward pass of the
temporal module -> cosine to the stored skill-text embeddings -> peaks of the confidence -> one skill
per segment -> mapped back to native frames. Given the episode's task and ``align_to_task``, the
segments instead follow the skills the task names, in order (``kisa_lerobot.model.chain_alignment``).
Without a task, a checkpoint that carries the offline refiner (``kisa_lerobot.model.refiner``; every
``kisa-train`` run fits one unless ``--refiner.enabled=false``) places the keyframes and names the
segments from the whole episode instead of the causal confidence peaks; ``refine=False`` keeps the
peaks (the paper's inference). The text encoder is never loaded: the checkpoint carries the
library's text embeddings. A dataset is streamed episode by episode (only the small per-frame
annotation arrays are kept), validated completely, and only then written through the atomic writer,
so a bad episode leaves nothing half-written.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from kisa_lerobot.cli import ConfigError, OutputExistsError, UserError
from kisa_lerobot.data.annotation import EpisodeAnnotation, Segment
from kisa_lerobot.data.dataset_io import check_episode_videos, episode_task
from kisa_lerobot.data.skill_library import SkillLibrary
from kisa_lerobot.encoders.base import NonFiniteEmbeddingError
from kisa_lerobot.encoders.embed import split_camera_key
from kisa_lerobot.encoders.sampling import EmptyEpisodeError
from kisa_lerobot.model.chain_alignment import (
    DEFAULT_SEPARATOR,
    TaskNotInLibraryError,
    align_chain,
    parse_chain,
)
from kisa_lerobot.model.inference import segment_from_similarity
from kisa_lerobot.pipeline.checkpoint import (
    CheckpointMismatchError,
    KisaCheckpoint,
    check_library,
    load_checkpoint,
)
from kisa_lerobot.pipeline.predict import to_native
from kisa_lerobot.pipeline.refinement import FittedRefiner
from kisa_lerobot.pipeline.streaming import PhaseTimes, TimedVisionEncoder, check_camera


class EpisodeTooShortError(UserError, ValueError):
    """An episode with fewer than 2 frames has no boundary to find."""


def selected_episodes(dataset, episodes: list[int] | None) -> list[int] | None:
    """``episodes`` sorted and deduplicated (None: all), or an error naming those not in ``dataset``."""
    if episodes is None:
        return None
    total = int(dataset.meta.total_episodes)
    unknown = sorted({int(e) for e in episodes} - set(range(total)))
    if unknown:
        raise ConfigError(
            f"Episodes {unknown[:20]} are not in {dataset.repo_id}, which has episodes 0..{total - 1}; "
            "pass indices from that range."
        )
    return sorted({int(e) for e in episodes})


@dataclass
class VideoAnnotation:
    """KISA's output for one video of ``length`` native frames.

    keyframes: int64 [K] native frames where a subtask finishes (last = length - 1)
    segment_skills: int64 [K]; frame_skills: int64 [T]; confidence: float32 [T] (f_i, interpolated
    between sampled frames); segments: native ``Segment``s; sampled_indices: int64 [T'] frames that
    went through the encoder; similarity: float64 [T', S] cosine of every sampled frame to every skill.
    """

    length: int
    keyframes: np.ndarray
    segment_skills: np.ndarray
    frame_skills: np.ndarray
    confidence: np.ndarray
    segments: tuple[Segment, ...]
    sampled_indices: np.ndarray
    similarity: np.ndarray
    skill_names: tuple[str, ...]

    def to_episode_annotation(self, episode_index: int) -> EpisodeAnnotation:
        return EpisodeAnnotation.from_keyframes(
            episode_index, self.length, self.keyframes, self.segment_skills.tolist(), self.confidence
        )

    def describe(self) -> list[str]:
        """``"frames 0-41: open the drawer"`` per segment."""
        return [
            f"frames {s.start}-{s.end}: {self.skill_names[s.skill] if s.skill >= 0 else 'unknown'}"
            for s in self.segments
        ]


class KisaAnnotator:
    """A trained temporal module + its skill library, encoders and peak parameters."""

    def __init__(
        self,
        checkpoint: KisaCheckpoint,
        vision_encoder=None,
        device: str | torch.device = "cpu",
        refine: bool = True,
    ):
        self.checkpoint = checkpoint
        self.device = torch.device(device)
        self.module = checkpoint.build_module(self.device)
        self.refiner = (
            FittedRefiner.from_checkpoint(checkpoint, self.device)
            if refine and checkpoint.has_refiner
            else None
        )
        self.text_embeddings = checkpoint.text_embeddings.float()
        self._vision = None
        if vision_encoder is not None:
            self._check_encoder(vision_encoder)
            self._vision = vision_encoder

    # ---- construction ------------------------------------------------------------------------------
    @classmethod
    def from_pretrained(
        cls, checkpoint_dir: str | Path, device: str = "auto", vision_encoder=None, refine: bool = True
    ) -> KisaAnnotator:
        """Load a checkpoint folder written by ``kisa-train``. ``vision_encoder`` may be passed to reuse
        a loaded backbone; it must be the one the checkpoint was trained with. ``refine``: use the
        checkpoint's offline refiner (if it has one) for episodes annotated without a task."""
        from kisa_lerobot.pipeline.training import resolve_device

        return cls(
            load_checkpoint(checkpoint_dir),
            vision_encoder=vision_encoder,
            device=resolve_device(device),
            refine=refine,
        )

    @property
    def library(self) -> SkillLibrary:
        return self.checkpoint.library

    @property
    def peak(self):
        return self.checkpoint.peak

    @property
    def vision_encoder(self):
        """The frozen vision encoder, built on first use from the checkpoint's spec."""
        if self._vision is None:
            from kisa_lerobot.encoders.registry import make_vision_encoder

            spec = self.checkpoint.vision
            enc = make_vision_encoder(spec.name, spec.weights, spec.image_size, device=str(self.device))
            self._check_encoder(enc)
            self._vision = enc
        return self._vision

    def _check_encoder(self, encoder) -> None:
        spec = self.checkpoint.vision
        if encoder.name != spec.id or int(encoder.dim) != spec.dim:
            raise CheckpointMismatchError(
                f"This checkpoint was trained on frame features of {spec.id} ({spec.dim}-d); the vision "
                f"encoder given is {encoder.name} ({encoder.dim}-d). Use the checkpoint's encoder "
                f"(make_vision_encoder({spec.name!r}, weights={spec.weights!r}, image_size={spec.image_size})) "
                "or a checkpoint trained on this one."
            )

    def _check_camera_count(self, camera_key: str) -> None:
        given, trained = split_camera_key(camera_key), self.checkpoint.cameras
        if len(given) != len(trained):
            raise CheckpointMismatchError(
                f"This checkpoint watches {len(trained)} camera(s) {trained}; camera_key={camera_key!r} names "
                f"{len(given)}. Give {len(trained)} camera key(s) joined with '+', in the order of the "
                "checkpoint's."
            )

    def _task_order(self, task: str, separator: str, episode: str) -> list[int]:
        """The library skills ``task`` chains, in order; the error names ``episode``."""
        try:
            return parse_chain(task, self.library.aliases(), separator)
        except TaskNotInLibraryError as e:
            raise TaskNotInLibraryError(f"{episode}: {e}") from None

    # ---- one episode -------------------------------------------------------------------------------
    def annotate_embeddings(
        self,
        embeddings: torch.Tensor,
        indices: np.ndarray,
        length: int,
        episode: str = "video",
        task: str | None = None,
        task_separator: str = DEFAULT_SEPARATOR,
    ) -> VideoAnnotation:
        """Annotate from frame embeddings [T', Dv] of the native frames ``indices`` of a ``length``-frame
        episode (as produced by the checkpoint's ``FrameSampling``), followed per frame by the robot
        state [T', Ds] when the checkpoint has ``state_keys``. With ``task`` (a chain of library
        skills joined by ``task_separator``), the segments are those skills in that order, placed by
        the chain alignment instead of the confidence peaks."""
        order = None if task is None else self._task_order(task, task_separator, episode)
        if order is not None:
            prior, align = self.checkpoint.chain_aligner()
        if length < 2 or len(indices) < 2:
            raise EpisodeTooShortError(
                f"{episode} has {length} frame(s); KISA needs at least 2 frames to place a keyframe. Drop "
                "episodes shorter than 2 frames (lerobot.datasets.dataset_tools.delete_episodes)."
            )
        emb = torch.as_tensor(embeddings).float()
        if emb.ndim != 2 or emb.shape[1] != self.module.frame_dim:
            state = self.checkpoint.state_keys
            raise CheckpointMismatchError(
                f"{episode}: embeddings of shape {tuple(emb.shape)} do not fit this checkpoint, which expects "
                f"[T, {self.module.frame_dim}] features of {self.checkpoint.vision.id} "
                f"(cameras {self.checkpoint.cameras})"
                + (
                    f" followed by the robot state {state} ({self.checkpoint.temporal.state_dim})."
                    if state
                    else "."
                )
            )
        if not torch.isfinite(emb).all():
            bad = int((~torch.isfinite(emb)).any(dim=-1).sum())
            raise NonFiniteEmbeddingError(
                f"{episode}: {bad} of {emb.shape[0]} frame embeddings contain NaN or inf; delete the embedding "
                "cache (it may be corrupt) and check the frames and the vision encoder's weights."
            )
        with torch.no_grad():
            v = self.module(emb[None].to(self.device))[0]
            text = torch.nn.functional.normalize(self.text_embeddings.to(self.device), dim=-1)
            sim = (torch.nn.functional.normalize(v, dim=-1) @ text.T).double().cpu().numpy()
        if order is None and self.refiner is not None:
            seg = self.refiner.segment_inputs(emb)
        elif order is None:
            seg = segment_from_similarity(sim, self.peak)
        else:
            seg = align_chain(sim, order, np.asarray(indices), prior, align)
        pred = to_native(seg, np.asarray(indices), int(length))
        ann = pred.to_annotation(0)
        return VideoAnnotation(
            length=int(length),
            keyframes=pred.keyframes,
            segment_skills=pred.segment_skills,
            frame_skills=np.asarray(ann.skill_index),
            confidence=pred.frame_confidence,
            segments=ann.segments,
            sampled_indices=np.asarray(indices, dtype=np.int64),
            similarity=sim,
            skill_names=self.library.names,
        )

    def annotate_video(
        self,
        frames: np.ndarray | dict[str, np.ndarray],
        skill_library: SkillLibrary | None = None,
        task: str | None = None,
        state: np.ndarray | None = None,
    ) -> VideoAnnotation:
        """Annotate uint8 frames [T, H, W, 3]; for a checkpoint that watches several cameras, a dict
        ``{camera_key: frames}`` with every camera of ``checkpoint.cameras``, all of the same length.
        ``state``: float [T, Ds], the robot state of every frame (the checkpoint's ``state_keys``, in
        order), required by a checkpoint trained with them.
        ``skill_library`` (optional) must equal the checkpoint's; a different one is refused with the
        list of differences. ``task`` (optional): the instruction as a chain of library skills, to
        align the segments to (see ``annotate_embeddings``)."""
        check_library(self.library, skill_library)
        cams = self.checkpoint.cameras
        if not isinstance(frames, dict):
            if len(cams) > 1:
                raise ValueError(
                    f"This checkpoint watches {len(cams)} cameras {cams}; pass annotate_video a dict "
                    "{camera_key: uint8 frames [T, H, W, 3]} with all of them."
                )
            frames = {cams[0]: frames}
        missing = [c for c in cams if c not in frames]
        if missing:
            raise ValueError(
                f"annotate_video: no frames for camera(s) {missing}; the checkpoint watches {cams}."
            )
        videos = [np.asarray(frames[c]) for c in cams]
        for cam, video in zip(cams, videos, strict=True):
            if video.ndim != 4 or video.shape[-1] != 3 or video.dtype != np.uint8:
                raise ValueError(
                    f"annotate_video expects uint8 frames [T, H, W, 3], got {video.dtype} {video.shape} "
                    f"for {cam}."
                )
        lengths = {cam: int(v.shape[0]) for cam, v in zip(cams, videos, strict=True)}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"annotate_video: the cameras' videos differ in length: {lengths}.")
        length = videos[0].shape[0]
        if length == 0:
            raise EmptyEpisodeError("The video has 0 frames; there is nothing to annotate.")
        if length < 2:
            raise EpisodeTooShortError("The video has 1 frame; KISA needs at least 2 frames.")
        keys, dim = self.checkpoint.state_keys, self.checkpoint.temporal.state_dim
        if keys and (state is None or np.shape(state) != (length, dim)):
            raise ValueError(
                f"This checkpoint also reads the robot state {keys} ({dim} features a frame); pass "
                f"annotate_video state= as a float array [{length}, {dim}], got "
                f"{None if state is None else np.shape(state)}."
            )
        if state is not None and not keys:
            raise ValueError("This checkpoint reads frames only (no state_keys); drop the state= argument.")
        indices = self.checkpoint.sampling.sample_indices(length)
        parts = [self.vision_encoder.encode_frames(v[indices]) for v in videos]
        if keys:
            parts.append(torch.as_tensor(np.asarray(state, dtype=np.float32)[indices]))
        return self.annotate_embeddings(torch.cat(parts, dim=-1), indices, length, task=task)

    # ---- datasets ----------------------------------------------------------------------------------
    def check_episodes(
        self,
        dataset,
        camera_key: str,
        episodes: list[int],
        align_to_task: bool = False,
        task_separator: str = DEFAULT_SEPARATOR,
    ) -> dict[int, str]:
        """Every check that needs no decoding, for ``episodes`` of ``dataset``: the camera(s), episode
        lengths, the checkpoint's state keys and, with ``align_to_task``, each task string's chain of
        skills. Returns the task strings (empty without ``align_to_task``)."""
        check_camera(dataset, camera_key)
        self._check_camera_count(camera_key)
        check_episode_videos(dataset, camera_key, episodes)
        for e in episodes:  # checked up front: nothing is decoded for a dataset that will fail
            n = int(dataset.meta.episodes[e]["length"])
            if n == 0:
                raise EmptyEpisodeError(
                    f"Episode {e} of {dataset.repo_id} has 0 frames; drop it before annotating."
                )
            if n < 2:
                raise EpisodeTooShortError(
                    f"Episode {e} of {dataset.repo_id} has 1 frame; KISA needs at least 2. Drop it first "
                    "(lerobot.datasets.dataset_tools.delete_episodes)."
                )
        if self.checkpoint.state_keys:  # a dataset without the checkpoint's state keys fails here
            from kisa_lerobot.data.state import check_state_keys

            dims = check_state_keys(dataset, self.checkpoint.state_keys, "the checkpoint's state_keys")
            if sum(dims) != self.checkpoint.temporal.state_dim:
                raise CheckpointMismatchError(
                    f"{dataset.repo_id}'s {self.checkpoint.state_keys} have {sum(dims)} features; the checkpoint "
                    f"was trained on {self.checkpoint.temporal.state_dim}."
                )
        tasks = {e: episode_task(dataset, e) for e in episodes} if align_to_task else {}
        if align_to_task:  # every task checked before any decoding
            self.checkpoint.chain_aligner()
            for e, task in tasks.items():
                self._task_order(task, task_separator, f"Episode {e} of {dataset.repo_id}")
        return tasks

    def annotate_episodes(
        self,
        dataset,
        camera_key: str | None = None,
        cache_dir: str | Path | None = None,
        episodes: list[int] | None = None,
        times: PhaseTimes | None = None,
        progress: bool = True,
        align_to_task: bool = False,
        task_separator: str = DEFAULT_SEPARATOR,
    ):
        """Yield ``(episode_index, VideoAnnotation)`` one episode at a time (decode -> encode -> module).
        With ``times``, seconds are added under ``decode``, ``encoder`` and ``temporal_peaks``.
        ``align_to_task``: each episode's segments follow the skills its task string names."""
        from kisa_lerobot.encoders.cache import EmbeddingCache
        from kisa_lerobot.encoders.embed import embed_dataset_episodes

        camera_key = camera_key or self.checkpoint.camera_key
        total = int(dataset.meta.total_episodes)
        wanted = list(range(total)) if episodes is None else [int(e) for e in episodes]
        tasks = self.check_episodes(dataset, camera_key, wanted, align_to_task, task_separator)
        states = {}
        if self.checkpoint.state_keys:
            from kisa_lerobot.data.state import episode_states

            states = episode_states(dataset, self.checkpoint.state_keys, wanted)
        times = times if times is not None else PhaseTimes()
        encoder = TimedVisionEncoder(self.vision_encoder, times)
        cache = EmbeddingCache(cache_dir) if cache_dir else None
        stream = embed_dataset_episodes(
            dataset, encoder, camera_key, self.checkpoint.sampling, cache, episodes=wanted, progress=False
        )
        bar = tqdm(total=len(wanted), desc="kisa-annotate", unit="ep", disable=not progress)
        try:
            while True:
                enc_before = times["encoder"]
                t0 = time.perf_counter()
                try:
                    ep_idx, indices, emb = next(stream)
                except StopIteration:
                    break
                times.add("decode", time.perf_counter() - t0 - (times["encoder"] - enc_before))
                t1 = time.perf_counter()
                length = int(dataset.meta.episodes[int(ep_idx)]["length"])
                if states:
                    emb = torch.cat([emb, torch.from_numpy(states[int(ep_idx)][indices])], dim=-1)
                result = self.annotate_embeddings(
                    emb,
                    indices,
                    length,
                    episode=f"Episode {ep_idx} of {dataset.repo_id}",
                    task=tasks.get(int(ep_idx)),
                    task_separator=task_separator,
                )
                times.add("temporal_peaks", time.perf_counter() - t1)
                bar.update()
                yield int(ep_idx), result
        finally:
            bar.close()  # on an error too, so the error does not share the bar's line

    def annotate_dataset(
        self,
        dataset,
        output_dir: str | Path,
        camera_key: str | None = None,
        repo_id: str | None = None,
        overwrite: bool = False,
        cache_dir: str | Path | None = None,
        push_to_hub: bool = False,
        hub_repo_id: str | None = None,
        private: bool = False,
        times: PhaseTimes | None = None,
        progress: bool = True,
        skill_library: SkillLibrary | None = None,
        align_to_task: bool = False,
        task_separator: str = DEFAULT_SEPARATOR,
        episodes: list[int] | None = None,
        keep_subtasks: bool = False,
    ) -> Path:
        """Write an annotated copy of ``dataset`` (a ``LeRobotDataset`` or a local root) at
        ``output_dir``; returns its path. ``push_to_hub`` uploads it as ``hub_repo_id`` (default
        ``repo_id``). ``skill_library`` (optional) must equal the checkpoint's. ``align_to_task``:
        segments follow the skills each episode's task names (see ``annotate_embeddings``).
        ``episodes``: annotate only those; the others are copied as the source has them.
        ``keep_subtasks``: keep the source's subtask rows (see ``write_annotated_dataset``)."""
        from kisa_lerobot.data import open_dataset

        check_library(self.library, skill_library)
        if isinstance(dataset, str | Path):
            dataset = open_dataset(None, root=dataset)
        output_dir = Path(output_dir).expanduser().resolve()
        if output_dir.exists() and not overwrite:  # before any decoding
            raise OutputExistsError(
                f"{output_dir} already exists; choose another output_dir or pass overwrite=True to replace it."
            )
        if push_to_hub and not (hub_repo_id or repo_id):
            raise ConfigError(
                "push_to_hub needs a repo id: pass repo_id (or hub_repo_id), e.g. 'user/my_dataset'."
            )
        episodes = selected_episodes(dataset, episodes)
        times = times if times is not None else PhaseTimes()
        annotations = {
            e: r.to_episode_annotation(e)
            for e, r in self.annotate_episodes(
                dataset, camera_key, cache_dir, episodes, times, progress, align_to_task, task_separator
            )
        }
        return self.write_annotations(
            dataset,
            annotations,
            output_dir,
            camera_key=camera_key,
            repo_id=repo_id,
            overwrite=overwrite,
            align_to_task=align_to_task,
            task_separator=task_separator,
            episodes=episodes,
            keep_subtasks=keep_subtasks,
            times=times,
            push_to_hub=push_to_hub,
            hub_repo_id=hub_repo_id,
            private=private,
        )

    def write_annotations(
        self,
        dataset,
        annotations: dict[int, EpisodeAnnotation],
        output_dir: str | Path,
        camera_key: str | None = None,
        repo_id: str | None = None,
        overwrite: bool = False,
        align_to_task: bool = False,
        task_separator: str = DEFAULT_SEPARATOR,
        episodes: list[int] | None = None,
        keep_subtasks: bool = False,
        times: PhaseTimes | None = None,
        push_to_hub: bool = False,
        hub_repo_id: str | None = None,
        private: bool = False,
    ) -> Path:
        """Write ``annotations`` (of ``episodes``, default every episode of ``dataset``) as its
        annotated copy at ``output_dir`` with this checkpoint's provenance, and push it if asked: the
        last step of ``annotate_dataset``, and the merge step of the sharded annotation."""
        from kisa_lerobot.data import write_annotated_dataset
        from kisa_lerobot.data.writer import default_provenance

        times = times if times is not None else PhaseTimes()
        provenance = default_provenance(
            annotator="kisa",
            checkpoint_sha256=self.checkpoint.sha256,
            parameters={
                "peak": self.peak.to_dict(),
                "align_to_task": align_to_task,
                # the offline refiner placed the keyframes of the episodes annotated without a task
                "refined": self.refiner is not None and not align_to_task,
                **(
                    {
                        "chain_alignment": self.checkpoint.chain_alignment["config"],
                        "task_separator": task_separator,
                    }
                    if align_to_task
                    else {}
                ),
                "vision_encoder": self.checkpoint.vision.id,
                "text_encoder": self.checkpoint.text.id,
                "camera_key": camera_key or self.checkpoint.camera_key,
                "state_keys": self.checkpoint.state_keys,
                "sampling": {
                    "stride": self.checkpoint.sampling.stride,
                    "num_frames": self.checkpoint.sampling.num_frames,
                },
                "checkpoint_step": self.checkpoint.step,
                "episodes": "all" if episodes is None else episodes,
            },
        )
        t0 = time.perf_counter()
        path = write_annotated_dataset(
            dataset,
            annotations,
            self.library,
            output_dir,
            repo_id,
            provenance,
            overwrite,
            keep_subtasks=keep_subtasks,
            partial=episodes is not None,
        )
        times.add("write", time.perf_counter() - t0)
        if push_to_hub:
            from kisa_lerobot.data.hub import push_annotated_dataset

            push_annotated_dataset(path, hub_repo_id or repo_id, private=private)
        return path
