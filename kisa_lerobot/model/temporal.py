"""The temporal enhancement module Phi: frozen frame features -> history-aware features in text space.

KISA scores frame ``i`` against a skill text with ``cos(v_i, psi(l))`` where ``v_i = Phi(x_0..x_i)_i``.
The paper's module is a Transformer encoder with a temporal positional encoding; ``v_i`` may depend on
frames ``0..i`` only (annotation is causal: a keyframe is where a subtask *has* finished). The official
code uses an unmasked encoder whose outputs see the future; here a causal attention mask gives all
``v_i`` of an episode in ONE forward pass and makes the independence from later frames exact.

The blocks are written out (pre-norm self-attention + feed-forward, as ``nn.TransformerEncoderLayer``
with ``norm_first=True``) so that the forward pass can return each layer's keys and values: the
losses re-encode thousands of spliced sequences ("this prefix of an episode, then these frames"), and
with causal attention the prefix's keys and values are exactly those of the main pass, so only the
appended frames need computing (``extend``). That is the same function as re-encoding the whole
spliced sequence (a test checks it), at a fraction of the cost.

``motion=True`` feeds each frame's change since the previous sampled frame, ``x_i - x_{i-1}``,
beside ``x_i`` (0 at the first frame; an appended frame's change is taken from the prefix's last
frame, so ``extend`` stays exact). A skill is a change of the scene, and frozen features of
consecutive frames differ by little: handing the module the difference lets it see motion without
having to learn to subtract through attention from a few hundred demonstrations. It is not in the
paper, so it is off by default (its Playtable A/B is in docs/results.md).

``state_dim > 0`` adds the robot's own state as a second stream: each frame's input is then
``[x_i (input_dim), s_i (state_dim)]``; ``s_i`` is normalised with the training dataset's statistics
(``state_mean`` / ``state_std``, buffers saved with the weights), embedded by a small MLP and added to
the projected frame features before the first block. Proprioception carries the direction of every
motion (left / right, push / pull), which globally pooled image features lose. With ``motion`` the
state's change is fed too. Keeping the state inside the per-frame input means the losses' spliced
histories and reversed clips carry it along unchanged.

``causal=False`` lets every frame attend to the whole episode (a key padding mask then hides the
padding); only the offline refiner uses it, and ``extend`` refuses it (a cached prefix is only exact
under causal attention). Such a module can also take the state's change over longer windows
(``state_windows``): which way the hand turned or pushed over a whole subtask is a sum of many small
frame-to-frame changes, and handing it over directly spares the module learning to integrate them.

The ``temporal=False`` variant is a per-frame MLP with the same input and output, used for the paper's
"w/o temporal module" ablation (Table 3).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import Tensor, nn


@dataclass
class TemporalConfig:
    """Sizes of the temporal module.

    The default (2 layers, 4 heads, width 256, feed-forward 4x) is CPU-sized on purpose: this project
    trains and annotates on a 2-core machine, where the paper's 6 layers x width 1024 (``paper()``)
    costs ~40x the FLOPs per frame and needs far more than the few thousand training episodes we have
    to be worth it. With width 256 a 100-frame episode is a few milliseconds on one core, so the
    module stays well below the vision encoder's cost at annotation time.
    """

    input_dim: int
    text_dim: int = 384
    num_layers: int = 2
    num_heads: int = 4
    width: int = 256
    dropout: float = 0.1
    ff_mult: int = 4
    temporal: bool = True
    # also feed each frame's change since the previous frame, x_i - x_{i-1} (0 at the first frame)
    motion: bool = False
    # Period base of the sinusoidal positional encoding (Vaswani et al.); positions are frame indices.
    max_period: float = 10000.0
    # robot-state features appended after the frame features (0 = vision only) and their MLP's width
    state_dim: int = 0
    state_width: int = 64
    # False = bidirectional attention (every output sees the whole episode): the offline refiner
    # (``kisa_lerobot.model.refiner``), never KISA's own module, whose confidence must be causal
    causal: bool = True
    # bidirectional modules only: also feed the state's change over these many frames back and ahead,
    # s_i - s_{i-k} and s_{i+k} - s_i (clamped at the episode's ends)
    state_windows: list[int] = field(default_factory=list)
    # bidirectional modules only: subtract the episode's mean frame embedding from every frame, so a
    # look that shifts the whole episode's embeddings (lighting, furniture colours) cancels out
    center_frames: bool = False

    def __post_init__(self) -> None:
        for name in ("input_dim", "text_dim", "width", "ff_mult", "num_heads"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"TemporalConfig.{name} must be positive, got {getattr(self, name)}.")
        if self.temporal and self.num_layers <= 0:
            raise ValueError("TemporalConfig.num_layers must be >= 1 for the temporal module.")
        if self.width % self.num_heads:
            raise ValueError(
                f"TemporalConfig.width ({self.width}) must be divisible by num_heads ({self.num_heads})."
            )
        if self.width % 2:
            raise ValueError(
                f"TemporalConfig.width must be even for the sinusoidal encoding, got {self.width}."
            )
        if self.state_dim < 0 or self.state_width <= 0:
            raise ValueError(
                f"TemporalConfig.state_dim must be >= 0 and state_width > 0, got {self.state_dim} / "
                f"{self.state_width}."
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"TemporalConfig.dropout must be in [0, 1), got {self.dropout}.")
        self.state_windows = [int(k) for k in self.state_windows]
        if self.center_frames and self.causal:
            raise ValueError(
                "TemporalConfig.center_frames reads the whole episode's mean: it needs causal=False."
            )
        if self.state_windows and (self.causal or not self.state_dim or min(self.state_windows) < 1):
            raise ValueError(
                "TemporalConfig.state_windows (frames >= 1) read later frames of the state: they need "
                f"causal=False and a state stream, got causal={self.causal}, state_dim={self.state_dim}, "
                f"windows {self.state_windows}."
            )

    @classmethod
    def paper(cls, input_dim: int, text_dim: int = 384) -> TemporalConfig:
        """The paper's size: 6 layers, 8 heads, hidden 1024 (the feed-forward ratio is not given: 4x)."""
        return cls(input_dim=input_dim, text_dim=text_dim, num_layers=6, num_heads=8, width=1024)

    def to_dict(self) -> dict:
        return asdict(self)


def sinusoidal_encoding(positions: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """[..., dim] sin/cos encoding of integer positions; defined for any length (no learned table)."""
    half = dim // 2
    freqs = torch.exp(
        -math.log(max_period) * torch.arange(half, dtype=torch.float32, device=positions.device) / half
    )
    angles = positions.to(torch.float32)[..., None] * freqs
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


def check_padding_mask(padding_mask: Tensor, batch: int, length: int) -> Tensor:
    """Validate a right-padded bool mask [B, T] (True = padding) and return per-episode lengths."""
    if padding_mask.shape != (batch, length) or padding_mask.dtype != torch.bool:
        raise ValueError(
            f"padding_mask must be bool [{batch}, {length}] (True = padded frame), "
            f"got {padding_mask.dtype} {tuple(padding_mask.shape)}."
        )
    lengths = (~padding_mask).sum(dim=1)
    expected = torch.arange(length, device=padding_mask.device)[None, :] >= lengths[:, None]
    if not torch.equal(expected, padding_mask):
        raise ValueError(
            "padding_mask must be right-padded (valid frames first, padding after them); "
            "put each episode's frames at the start of its row."
        )
    if bool((lengths == 0).any()):
        raise ValueError("padding_mask has an episode with no valid frame; drop empty episodes first.")
    return lengths


class AttentionBlock(nn.Module):
    """Pre-norm block: ``h + attn(LN(h))`` then ``h + FF(LN(h))``; attention is causal unless
    ``causal=False`` (then ``forward`` takes the keys' padding mask)."""

    def __init__(self, width: int, heads: int, ff_mult: int, dropout: float, causal: bool = True):
        super().__init__()
        self.heads = heads
        self.causal = causal
        self.norm1 = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width)
        self.ff = nn.Sequential(
            nn.Linear(width, width * ff_mult),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(width * ff_mult, width),
        )
        self.drop = nn.Dropout(dropout)
        self.attn_dropout = dropout

    def _qkv(self, h: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        q, k, v = rearrange(
            self.qkv(self.norm1(h)), "b t (three n d) -> three b n t d", three=3, n=self.heads
        )
        return q, k, v

    def _finish(self, h: Tensor, attended: Tensor) -> Tensor:
        h = h + self.drop(self.out(rearrange(attended, "b n t d -> b t (n d)")))
        return h + self.drop(self.ff(self.norm2(h)))

    def forward(self, h: Tensor, padding_mask: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Full pass over [B, T, W]; also returns this layer's keys and values [B, H, T, d].
        ``padding_mask`` [B, T] (True = padding) matters only without the causal mask."""
        q, k, v = self._qkv(h)
        p = self.attn_dropout if self.training else 0.0
        if self.causal:
            attended = F.scaled_dot_product_attention(q, k, v, dropout_p=p, is_causal=True)
        else:
            keys = None if padding_mask is None else ~padding_mask[:, None, None, :]
            attended = F.scaled_dot_product_attention(q, k, v, attn_mask=keys, dropout_p=p)
        return self._finish(h, attended), k, v

    def extend(
        self, h: Tensor, past_k: Tensor, past_v: Tensor, past_valid: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Appended frames [M, n, W] attending to a cached prefix (keys/values [M, H, P, d], bool
        ``past_valid`` [M, P]) and causally to each other; returns new hidden states and their k, v."""
        q, k, v = self._qkv(h)
        n = h.shape[1]
        own = torch.ones(n, n, dtype=torch.bool, device=h.device).tril()
        mask = torch.cat([past_valid[:, None, :].expand(-1, n, -1), own[None].expand(len(h), -1, -1)], dim=2)
        p = self.attn_dropout if self.training else 0.0
        attended = F.scaled_dot_product_attention(
            q,
            torch.cat([past_k, k], dim=2),
            torch.cat([past_v, v], dim=2),
            attn_mask=mask[:, None],
            dropout_p=p,
        )
        return self._finish(h, attended), k, v


@dataclass
class PrefixCache:
    """Per-layer keys and values of a full forward pass: ``keys[l]`` / ``values[l]`` [B, H, T, d],
    and its input frames [B, T, Dv] (the motion input of an appended frame needs the one before)."""

    keys: list[Tensor]
    values: list[Tensor]
    inputs: Tensor | None = None


class TemporalModule(nn.Module):
    """``forward(x [B,T,Dv], padding_mask [B,T] | None) -> v [B,T,Dt]`` (not normalised).

    Padding must be on the right. Because padded frames come after every valid frame, the causal mask
    already hides them from every valid query, so valid outputs do not depend on padding at all (no key
    padding mask is needed, which also avoids fully-masked rows); padded outputs are set to zero.
    """

    def __init__(self, config: TemporalConfig):
        super().__init__()
        self.config = config
        c = config
        features = 2 * c.input_dim if c.motion else c.input_dim
        self.input_norm = nn.LayerNorm(features)
        self.input_proj = nn.Linear(features, c.width)
        if c.temporal:
            self.blocks = nn.ModuleList(
                AttentionBlock(c.width, c.num_heads, c.ff_mult, c.dropout, c.causal)
                for _ in range(c.num_layers)
            )
            self.mlp = None
        else:
            self.blocks = nn.ModuleList()
            self.mlp = nn.Sequential(nn.GELU(), nn.Dropout(c.dropout), nn.Linear(c.width, c.width), nn.GELU())
        self.output_norm = nn.LayerNorm(c.width)
        self.output_proj = nn.Linear(c.width, c.text_dim)
        self.state_mlp = None
        if c.state_dim:
            n = c.state_dim * (1 + int(c.motion) + 2 * len(c.state_windows))
            self.state_mlp = nn.Sequential(
                nn.Linear(n, c.state_width), nn.GELU(), nn.Linear(c.state_width, c.width)
            )
            self.register_buffer("state_mean", torch.zeros(c.state_dim))
            self.register_buffer("state_std", torch.ones(c.state_dim))

    def set_state_stats(self, mean: Tensor, std: Tensor) -> None:
        """The training dataset's per-feature mean and std of the state stream (std floored at 1e-6)."""
        self.state_mean.copy_(torch.as_tensor(mean, dtype=torch.float32).reshape(self.config.state_dim))
        self.state_std.copy_(
            torch.as_tensor(std, dtype=torch.float32).reshape(self.config.state_dim).clamp(min=1e-6)
        )

    @property
    def frame_dim(self) -> int:
        """Features per frame: the frame embedding plus the state stream."""
        return self.config.input_dim + self.config.state_dim

    def _check_input(self, x: Tensor) -> None:
        if x.ndim != 3 or x.shape[-1] != self.frame_dim:
            state = f" + {self.config.state_dim} state features" if self.config.state_dim else ""
            raise ValueError(
                f"TemporalModule expects frame embeddings [B, T, {self.config.input_dim}{state}], got "
                f"{tuple(x.shape)}; check that the checkpoint matches the vision encoder and state keys."
            )

    def _embed(
        self, x: Tensor, positions: Tensor, before: Tensor | None = None, lengths: Tensor | None = None
    ) -> Tensor:
        """``before`` [B, D]: the frame preceding ``x[:, 0]`` (None: ``x`` starts the episode);
        ``lengths`` [B]: valid frames per row (for ``state_windows``; None = all)."""
        d = self.config.input_dim
        streams = [x[..., :d], x[..., d:]]  # frame features, robot state (empty without one)
        prev = None if before is None else [before[:, None, :d], before[:, None, d:]]
        if self.state_mlp is not None:
            streams[1] = (streams[1] - self.state_mean) / self.state_std
            if prev is not None:
                prev[1] = (prev[1] - self.state_mean) / self.state_std
        windows = self._state_windows(streams[1], lengths) if self.config.state_windows else []
        if self.config.center_frames:
            streams[0] = streams[0] - self._episode_mean(streams[0], lengths)
        if self.config.motion:
            streams = [
                torch.cat([t, torch.diff(t, dim=1, prepend=t[:, :1] if prev is None else p)], dim=-1)
                for t, p in zip(streams, prev or [None, None], strict=True)
            ]
        if windows:
            streams[1] = torch.cat([streams[1], *windows], dim=-1)
        h = self.input_proj(self.input_norm(streams[0]))
        if self.state_mlp is not None:
            h = h + self.state_mlp(streams[1])
        if self.mlp is not None:
            return self.mlp(h)
        return h + sinusoidal_encoding(positions, self.config.width, self.config.max_period).to(h.dtype)

    @staticmethod
    def _episode_mean(frames: Tensor, lengths: Tensor | None) -> Tensor:
        """[B, 1, D] mean of each row's valid frames (padding never counts)."""
        if lengths is None:
            return frames.mean(dim=1, keepdim=True)
        valid = (torch.arange(frames.shape[1], device=frames.device)[None] < lengths[:, None]).to(
            frames.dtype
        )
        total = (frames * valid[..., None]).sum(dim=1, keepdim=True)
        return total / valid.sum(dim=1).clamp(min=1)[:, None, None]

    def _state_windows(self, state: Tensor, lengths: Tensor | None) -> list[Tensor]:
        """``s_i - s_{i-k}`` and ``s_{i+k} - s_i`` for every window ``k``, indices clamped to each
        row's valid frames (padding never leaks in)."""
        batch, length, _ = state.shape
        t = torch.arange(length, device=state.device)[None].expand(batch, -1)
        last = (torch.full((batch,), length, device=state.device) if lengths is None else lengths) - 1

        def at(index: Tensor) -> Tensor:
            return torch.gather(state, 1, index[..., None].expand(-1, -1, state.shape[-1]))

        out = []
        for k in self.config.state_windows:
            back, ahead = (t - k).clamp(min=0), torch.minimum(t + k, last[:, None]).clamp(min=0)
            out += [state - at(back), at(ahead) - state]
        return out

    def forward(self, x: Tensor, padding_mask: Tensor | None = None) -> Tensor:
        return self.forward_with_cache(x, padding_mask)[0]

    def forward_with_cache(self, x: Tensor, padding_mask: Tensor | None = None) -> tuple[Tensor, PrefixCache]:
        """``forward`` plus every layer's keys and values, for ``extend``."""
        self._check_input(x)
        batch, length, _ = x.shape
        lengths = None if padding_mask is None else check_padding_mask(padding_mask, batch, length)
        h = self._embed(x, torch.arange(length, device=x.device)[None], lengths=lengths)
        cache = PrefixCache([], [], x)
        for block in self.blocks:
            h, k, v = block(h, padding_mask)
            cache.keys.append(k)
            cache.values.append(v)
        out = self.output_proj(self.output_norm(h))
        if padding_mask is not None:
            out = out.masked_fill(padding_mask[..., None], 0.0)
        return out, cache

    def extend(self, cache: PrefixCache, rows: Tensor, prefix_lengths: Tensor, x_new: Tensor) -> Tensor:
        """Outputs [M, n, Dt] for frames ``x_new`` [M, n, Dv] appended after the first
        ``prefix_lengths[j]`` frames of batch row ``rows[j]`` of the pass that built ``cache``; the
        appended frames sit at positions ``prefix_lengths[j] + 0..n-1``. Equal (up to float rounding)
        to ``forward`` on the spliced sequence; outputs after a sequence's true end are don't-care."""
        if not self.config.causal:
            raise ValueError("extend needs causal attention; this module was built with causal=False.")
        self._check_input(x_new)
        n = x_new.shape[1]
        positions = prefix_lengths[:, None] + torch.arange(n, device=x_new.device)[None]
        before = None
        if self.config.motion:
            last = (prefix_lengths - 1).clamp(min=0)
            before = torch.where((prefix_lengths > 0)[:, None], cache.inputs[rows, last], x_new[:, 0])
        h = self._embed(x_new, positions, before)
        if self.blocks:
            total = cache.keys[0].shape[2]
            past_valid = torch.arange(total, device=x_new.device)[None] < prefix_lengths[:, None]
            for block, k, v in zip(self.blocks, cache.keys, cache.values, strict=True):
                h, _, _ = block.extend(h, k[rows], v[rows], past_valid)
        return self.output_proj(self.output_norm(h))
