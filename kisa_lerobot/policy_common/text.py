"""Frozen MiniLM instruction embeddings for the policies, cached per string.

Why a cache: the training set has a handful of distinct instructions but every batch repeats
them, so each string is embedded once per process. The encoder is deliberately not an
``nn.Module`` attribute of the policy: it is frozen, shipped by a PyPI wheel, and must not be
written into (or expected from) the policy's ``model.safetensors``.

Three views are offered: the pooled, unit-norm sentence embedding (LCBC's conditioning, the same
vector as ``kisa_lerobot.encoders.minilm.MiniLMEncoder.encode_texts``), the per-token hidden
states (LISA's skill predictor attends over instruction tokens) and one pooled embedding per
clause of a chained instruction ("open the drawer, then press the button"), for a skill predictor
that must find the current step of a chain: a clause's embedding names its skill the same way in
every chain it appears in, while token states of a whole chain mix its clauses.
"""

from __future__ import annotations

import re
import threading
from functools import lru_cache

import torch
from torch.nn.utils.rnn import pad_sequence

from kisa_lerobot.encoders import make_text_encoder
from kisa_lerobot.encoders.minilm import FEATURE_DIM, MiniLMEncoder

TEXT_DIM = FEATURE_DIM
SUPPORTED_ENCODERS = ("minilm",)
DEFAULT_CLAUSE_SEPARATOR = r"\s*(?:[,;.]\s*)?\bthen\b\s*|\s*[;.]\s+"
"""Splits "a, then b", "a then b", "a. Then b", "a; b" and "a. b" into clauses (matched ignoring case)."""


def split_clauses(text: str, separator: str = DEFAULT_CLAUSE_SEPARATOR) -> list[str]:
    """The non-empty clauses of ``text`` split at the regular expression ``separator`` (the whole text
    when nothing matches); a trailing full stop is dropped."""
    parts = [p.strip().rstrip(".").strip() for p in re.split(separator, text, flags=re.IGNORECASE)]
    parts = [p for p in parts if p]
    return parts or [text.strip()]


class InstructionEmbedder:
    """Embeds instruction strings with a frozen MiniLM; results are cached per string on CPU."""

    def __init__(self, name: str = "minilm", max_tokens: int = 32):
        if name not in SUPPORTED_ENCODERS:
            raise ValueError(
                f"Unknown text encoder {name!r} for the policy; supported: {SUPPORTED_ENCODERS}. "
                "Set --policy.text_encoder=minilm."
            )
        self.name = name
        self.max_tokens = max_tokens
        self.dim = TEXT_DIM
        self._encoder: MiniLMEncoder | None = None
        self._pooled: dict[str, torch.Tensor] = {}
        self._tokens: dict[str, torch.Tensor] = {}
        self._lock = threading.Lock()

    @property
    def encoder(self) -> MiniLMEncoder:
        if self._encoder is None:
            self._encoder = _load_minilm()
        return self._encoder

    def clauses(
        self, texts, separator: str = DEFAULT_CLAUSE_SEPARATOR, device: torch.device | str = "cpu"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-clause unit-norm sentence embeddings [B, K, 384] (K = most clauses in the batch, in
        order) and a validity mask [B, K]."""
        texts = self._check(texts)
        split = [split_clauses(t, separator) for t in texts]
        flat = self.pooled([c for parts in split for c in parts])
        return _padded(list(flat.split([len(parts) for parts in split])), device)

    @staticmethod
    def _check(texts) -> list[str]:
        if isinstance(texts, str):
            texts = [texts]
        texts = list(texts)
        bad = [t for t in texts if not isinstance(t, str) or not t.strip()]
        if bad:
            raise ValueError(
                f"The policy needs a non-empty instruction string per sample (batch key 'task'); got {bad[:3]!r}."
            )
        return texts

    def pooled(self, texts, device: torch.device | str = "cpu") -> torch.Tensor:
        """[B, 384] unit-norm sentence embeddings."""
        texts = self._check(texts)
        with self._lock:
            missing = sorted({t for t in texts if t not in self._pooled})
            if missing:
                for t, e in zip(missing, self.encoder.encode_texts(missing), strict=True):
                    self._pooled[t] = e
        return torch.stack([self._pooled[t] for t in texts]).to(device)

    def tokens(self, texts, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """Per-token hidden states [B, L, 384] and a validity mask [B, L] (True = real token)."""
        texts = self._check(texts)
        with self._lock:
            missing = sorted({t for t in texts if t not in self._tokens})
            if missing:
                enc = self.encoder
                tok = enc.tokenizer(
                    missing, padding=True, truncation=True, max_length=self.max_tokens, return_tensors="pt"
                ).to(enc.device)
                with torch.no_grad():
                    hidden = enc.model(**tok).last_hidden_state.float().cpu()
                lengths = tok["attention_mask"].sum(1).cpu()
                for t, h, n in zip(missing, hidden, lengths, strict=True):
                    self._tokens[t] = h[: int(n)].clone()
        return _padded([self._tokens[t] for t in texts], device)


def _padded(seqs: list[torch.Tensor], device) -> tuple[torch.Tensor, torch.Tensor]:
    """Variable-length [L_i, D] sequences -> zero-padded [B, L, D] and a validity mask [B, L]."""
    lengths = torch.tensor([s.shape[0] for s in seqs])
    mask = torch.arange(int(lengths.max()))[None] < lengths[:, None]
    return pad_sequence(seqs, batch_first=True).to(device), mask.to(device)


@lru_cache(maxsize=1)
def _load_minilm() -> MiniLMEncoder:
    """One MiniLM per process (its first load costs seconds; every policy instance shares it)."""
    encoder = make_text_encoder("minilm", device="cpu")
    if not isinstance(encoder, MiniLMEncoder):  # the token view below needs its tokenizer and BERT
        raise TypeError(
            f"make_text_encoder('minilm') returned {type(encoder).__name__}, expected MiniLMEncoder"
        )
    return encoder


@lru_cache(maxsize=4)
def get_instruction_embedder(name: str = "minilm", max_tokens: int = 32) -> InstructionEmbedder:
    """Process-wide embedder, so the per-string cache is shared by policies built in one process."""
    return InstructionEmbedder(name=name, max_tokens=max_tokens)
