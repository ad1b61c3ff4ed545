"""Raw backbone similarity (the paper's LIV-L): KISA's inference on the frozen frame features
themselves, ``f_i = max_s cos(x_i, psi(l_s))``. Only meaningful when the vision and text encoders were
trained into one space (CLIP, LIV); EfficientNet-Lite0 + MiniLM do not share one, so this baseline is
refused for them rather than reported as noise."""

from __future__ import annotations

import numpy as np

from kisa_lerobot.model.inference import PeakConfig, Segmentation, segment_episode


def raw_similarity_segment(
    frame_embeddings, text_embeddings, config: PeakConfig, aligned: bool
) -> Segmentation:
    """``aligned`` must state that the encoders share an embedding space (e.g. from the encoder
    registry); dimensions must agree."""
    if not aligned:
        raise ValueError(
            "Raw backbone similarity needs an aligned image-text backbone (CLIP or LIV weights); the "
            "configured vision and text encoders do not share an embedding space. Drop this baseline or "
            "configure an aligned encoder pair."
        )
    fd, td = np.shape(frame_embeddings)[-1], np.shape(text_embeddings)[-1]
    if fd != td:
        raise ValueError(
            f"Frame embeddings are {fd}-d but text embeddings are {td}-d; they must share a space."
        )
    return segment_episode(frame_embeddings, text_embeddings, config)
