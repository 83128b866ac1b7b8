"""Pre-LN transformer blocks written out by hand so that the context can be cached.

``nn.TransformerEncoderLayer`` hides its keys and values; LACO's conditioned predictor
needs them: for one (image, prompt) the context tokens' per-layer keys and values are
computed once (:meth:`TransformerBlock.context_forward`) and every queried state then
only pays for its own token's path through the layers (:meth:`TransformerBlock.state_forward`),
its query attending to ``[cached context K/V, its own K/V]``.

All three paths (``forward`` over a masked sequence, ``context_forward``,
``state_forward``) use the same weights and the same arithmetic, so with an attention
mask that blocks context -> state attention, ``forward`` and the cached pair compute the
same function (to float rounding; the tests check 1e-5 in float32).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class TransformerBlock(nn.Module):
    """``x + attn(LN(x))`` then ``x + mlp(LN(x))`` with a fused QKV projection.

    Args:
        d_model: token width.
        n_heads: attention heads (``d_model`` must be divisible by it).
        mlp_ratio: hidden width of the MLP as a multiple of ``d_model``.
        dropout: dropout on attention weights and on both residual branches; applied only
            in :meth:`forward` when asked to (the cached inference paths never drop).
    """

    def __init__(self, d_model: int, n_heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0) -> None:
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model ({d_model}) must be divisible by n_heads ({n_heads})")
        self.d_model, self.n_heads, self.head_dim = d_model, n_heads, d_model // n_heads
        self.dropout = float(dropout)
        hidden = int(round(d_model * mlp_ratio))
        self.norm1 = nn.LayerNorm(d_model)
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.proj = nn.Linear(d_model, d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.fc1 = nn.Linear(d_model, hidden)
        self.fc2 = nn.Linear(hidden, d_model)

    # -- shared pieces -------------------------------------------------------------------

    def _heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(..., T, d)`` tokens -> q, k, v of shape ``(..., H, T, head_dim)``."""
        *lead, t, _ = x.shape
        qkv = self.qkv(self.norm1(x)).view(*lead, t, 3, self.n_heads, self.head_dim)
        q, k, v = qkv.movedim(-4, -2).unbind(-4)  # each (..., H, T, dh)
        return q, k, v

    def _merge(self, a: torch.Tensor) -> torch.Tensor:
        """``(..., H, T, dh)`` -> ``(..., T, d)``."""
        return a.transpose(-3, -2).flatten(-2)

    def _mlp(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(self.norm2(x))))

    # -- training / full path ---------------------------------------------------------------

    def forward(self, x: torch.Tensor, attn_mask: torch.Tensor | None, dropout_active: bool = False) -> torch.Tensor:
        """One block over whole sequences.

        Args:
            x: ``(B, T, d)`` tokens.
            attn_mask: boolean, broadcastable to ``(B, H, T, T)``; ``True`` = the query
                (row) may attend to the key (column). ``None`` = everything attends.
            dropout_active: apply ``self.dropout`` (training only).
        """
        p = self.dropout if dropout_active else 0.0
        q, k, v = self._heads(x)
        a = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, dropout_p=p)
        x = x + F.dropout(self.proj(self._merge(a)), p, training=dropout_active)
        return x + F.dropout(self._mlp(x), p, training=dropout_active)

    # -- cached inference path -----------------------------------------------------------

    def context_forward(self, x: torch.Tensor, key_valid: torch.Tensor | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The context tokens of one (image, prompt) -- or of a batch of them -- attending
        only among themselves.

        Args:
            x: ``(Tc, d)`` context tokens, or ``(G, Tc, d)`` for ``G`` contexts at once.
            key_valid: ``None`` (every token real: the single-context predictor removes text
                padding first, which is exact because padding keys are masked out of every
                query and padding outputs are not averaged) or ``(G, Tc)`` bool, ``True`` =
                real token, for batched contexts whose prompts pad to a common length.

        Returns:
            ``(x_out, k, v)``: the block's output (shape of ``x``) and this layer's keys and
            values ``([G,] H, Tc, dh)``, which every state token's query attends to.
        """
        q, k, v = self._heads(x)
        mask = None if key_valid is None else key_valid[..., None, None, :]
        a = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        x = x + self.proj(self._merge(a))
        return x + self._mlp(x), k, v

    def state_forward(self, s: torch.Tensor, k_ctx: torch.Tensor, v_ctx: torch.Tensor,
                      key_valid: torch.Tensor | None = None) -> torch.Tensor:
        """A batch of state tokens, each attending to ``[cached context, itself]``.

        The state tokens of different rows never see each other (each row is one
        independent query), so the per-row softmax runs over ``Tc + 1`` keys: the shared
        context keys plus the row's own key. Materialising ``B`` copies of the context K/V
        is avoided: context scores are one batched matmul ``(H, B, dh) @ (H, dh, Tc)``.

        Args:
            s: ``(B, d)`` state tokens entering this block, or ``(G, B, d)``: ``B`` states
                for each of ``G`` contexts (grouped training).
            k_ctx, v_ctx: ``([G,] H, Tc, dh)`` from :meth:`context_forward`.
            key_valid: ``None`` or ``(G, Tc)`` bool, as in :meth:`context_forward`.

        Returns:
            state tokens leaving this block, the shape of ``s``.
        """
        *lead, b, _ = s.shape
        qkv = self.qkv(self.norm1(s)).view(*lead, b, 3, self.n_heads, self.head_dim)
        q, k, v = (t.transpose(-3, -2) for t in qkv.unbind(-3))  # each ([G,] H, B, dh)
        q = q * (1.0 / math.sqrt(self.head_dim))
        ctx_scores = q @ k_ctx.transpose(-1, -2)  # ([G,] H, B, Tc)
        if key_valid is not None:
            ctx_scores = ctx_scores.masked_fill(~key_valid[..., None, None, :], float("-inf"))
        scores = torch.cat([ctx_scores, (q * k).sum(-1, keepdim=True)], dim=-1)
        w = torch.softmax(scores, dim=-1)
        tc = k_ctx.shape[-2]
        a = w[..., :tc] @ v_ctx + w[..., tc:] * v  # ([G,] H, B, dh)
        s = s + self.proj(a.transpose(-3, -2).reshape(*lead, b, self.d_model))
        return s + self._mlp(s)
