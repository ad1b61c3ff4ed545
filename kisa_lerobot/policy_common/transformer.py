"""The decision-transformer backbone shared by LCBC and LISA's low level.

Tokens: ``P`` conditioning prefix tokens (instruction or skill), then the interleaved window
``s_1, a_1, s_2, a_2, ..., s_T`` (the last action is what we predict, so it is not a token); each
state token's output is the chunk of its action and the next ``chunk_size - 1``.
With ``action_tokens=False`` the window is ``s_1, ..., s_T`` only: with few demonstrations a model
that sees its past actions learns to copy them (actions are smooth, so ``a_{t-1}`` predicts ``a_t``
well on the data), which fits the training set but compounds its own errors in closed loop
("copycat" behaviour cloning; docs/results.md has the study's figures).
A causal mask makes the prediction read at ``s_i`` depend on the prefix, states ``<= i`` and
actions ``< i`` only, so one pass trains every position of the window and a rollout can feed the
same window it was trained on. Padded history (before the episode start) is masked as keys; the
prefix is never padded, so every query has at least one visible key (no NaN rows).
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn

from kisa_lerobot.policy_common.features import action_dim, state_dim


def causal_encoder(d_model: int, n_heads: int, n_layers: int, dropout: float) -> nn.TransformerEncoder:
    """Pre-norm GELU transformer encoder (masking is supplied per call)."""
    layer = nn.TransformerEncoderLayer(
        d_model=d_model,
        nhead=n_heads,
        dim_feedforward=4 * d_model,
        dropout=dropout,
        activation="gelu",
        batch_first=True,
        norm_first=True,
    )
    return nn.TransformerEncoder(layer, num_layers=n_layers, enable_nested_tensor=False)


class DecisionTransformer(nn.Module):
    """Causal transformer over (state, action) tokens that predicts, at each state token, the chunk of
    its action and the next ``chunk_size - 1``."""

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        context_length: int,
        d_model: int = 128,
        n_heads: int = 4,
        n_layers: int = 2,
        dropout: float = 0.1,
        action_tokens: bool = True,
        chunk_size: int = 1,
    ):
        super().__init__()
        self.context_length = context_length
        self.action_tokens = action_tokens
        self.chunk_size = chunk_size
        self.embed_state = nn.Linear(state_dim, d_model)
        self.embed_action = nn.Linear(action_dim, d_model) if action_tokens else None
        self.embed_position = nn.Embedding(context_length, d_model)
        self.embed_type = nn.Embedding(3, d_model)  # 0 prefix, 1 state, 2 action
        self.input_norm = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)
        self.encoder = causal_encoder(d_model, n_heads, n_layers, dropout)
        self.output_norm = nn.LayerNorm(d_model)
        self.head = nn.Linear(d_model, chunk_size * action_dim)

    @classmethod
    def for_policy(cls, config, n_layers: int) -> DecisionTransformer:
        """The window model of an LCBC / LISA config (``HistoryWindowConfig`` fields)."""
        return cls(
            state_dim(config),
            action_dim(config),
            config.context_length,
            d_model=config.d_model,
            n_heads=config.n_heads,
            n_layers=n_layers,
            dropout=config.dropout,
            action_tokens=config.action_history,
            chunk_size=config.chunk_size,
        )

    def forward(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        prefix: torch.Tensor,
        valid: torch.Tensor,
        state_condition: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """states [B,T,S], actions [B,T,A] (the last one is ignored), prefix [B,P,d], valid [B,T] bool,
        state_condition [B,T,d] added to the state tokens (LISA's per-step skill). Returns the chunk
        predicted at every state, [B,T,k,A]."""
        b, t, _ = states.shape
        if t > self.context_length:
            raise ValueError(f"window of {t} steps exceeds context_length={self.context_length}")
        p = prefix.shape[1]
        pos = self.embed_position(torch.arange(t, device=states.device))[None]
        s_tok = self.embed_state(states) + pos + self.embed_type.weight[1]
        if state_condition is not None:
            s_tok = s_tok + state_condition
        if self.action_tokens:
            a_tok = self.embed_action(actions) + pos + self.embed_type.weight[2]
            window = rearrange(torch.stack([s_tok, a_tok], dim=2), "b t two d -> b (t two) d")[:, :-1]
            window_valid = rearrange(torch.stack([valid, valid], dim=2), "b t two -> b (t two)")[:, :-1]
        else:
            window, window_valid = s_tok, valid
        tokens = torch.cat([prefix + self.embed_type.weight[0], window], dim=1)
        tokens = self.dropout(self.input_norm(tokens))

        n = tokens.shape[1]
        causal = torch.triu(torch.ones(n, n, dtype=torch.bool, device=states.device), diagonal=1)
        key_pad = torch.cat([torch.zeros(b, p, dtype=torch.bool, device=states.device), ~window_valid], dim=1)
        hidden = self.encoder(tokens, mask=causal, src_key_padding_mask=key_pad)
        # the state tokens: positions p, p+2, ... when interleaved with actions, p, p+1, ... otherwise
        state_hidden = hidden[:, p :: 2 if self.action_tokens else 1]
        out = self.head(self.output_norm(state_hidden))
        return rearrange(out, "b t (k a) -> b t k a", k=self.chunk_size)


def encode_after_prefix(
    encoder: nn.TransformerEncoder,
    prefix: torch.Tensor,
    prefix_pad: torch.Tensor,
    tokens: torch.Tensor,
    tokens_pad: torch.Tensor,
) -> torch.Tensor:
    """The outputs at `tokens` of a pre-norm `encoder` run over ``[prefix; tokens]`` where the prefix
    attends to itself only and token ``i`` to the whole prefix and tokens ``<= i``.

    Same result as one pass over the concatenation with that block mask (tested), but the prefix's
    own feed-forward / query work is skipped in the last layer, whose prefix outputs nobody reads:
    LISA's skill predictor has a ~40-token instruction prefix and 10 state tokens, so a 1-layer
    predictor costs ~5x less per step. prefix [B,P,d], prefix_pad [B,P] (True = padding), tokens
    [B,T,d], tokens_pad [B,T]."""
    p, t = prefix.shape[1], tokens.shape[1]
    causal = torch.triu(torch.ones(t, t, dtype=torch.bool, device=tokens.device), diagonal=1)
    blocked = torch.cat([torch.zeros(t, p, dtype=torch.bool, device=tokens.device), causal], dim=1)
    pad = torch.cat([prefix_pad, tokens_pad], dim=1)
    layers = list(encoder.layers)
    for i, layer in enumerate(layers):
        if not layer.norm_first:
            raise ValueError("encode_after_prefix needs pre-norm layers (norm_first=True).")
        keys = layer.norm1(torch.cat([prefix, tokens], dim=1))
        attn = layer.self_attn(
            keys[:, p:], keys, keys, attn_mask=blocked, key_padding_mask=pad, need_weights=False
        )[0]
        tokens = tokens + layer.dropout1(attn)
        hidden = layer.linear2(layer.dropout(layer.activation(layer.linear1(layer.norm2(tokens)))))
        tokens = tokens + layer.dropout2(hidden)
        if i < len(layers) - 1:
            prefix = layer(prefix, src_key_padding_mask=prefix_pad)
    return tokens if encoder.norm is None else encoder.norm(tokens)
