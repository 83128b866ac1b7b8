"""LACO: the language-conditioned collision network and its conditioned predictors.

LACO (paper section 3.2) predicts, from frozen image tokens, frozen prompt tokens and a
7-DoF configuration ``q``, the logit ``y_l`` that ``q`` collides with something the prompt
does not allow, plus the auxiliary logit ``y`` that ``q`` collides with anything.

Sequence: ``[image tokens (Ti), valid text tokens (Tt'), one state token]``; each token is
projected to ``d_model`` and gets a learned modality-type embedding (CLIP's tokens already
carry their positions). A pre-LN transformer runs over it; its output tokens are averaged
over the *valid* tokens (image + non-padding text + state), the mean is layer-normed (as in
the public LACO code) and two MLP heads read it.

Attention modes (``LacoNetworkConfig.attention``):

``full``
    every valid token attends to every valid token (the paper). The state changes every
    token, so a conditioned query recomputes the whole sequence per state.
``context_cached``
    image and text tokens do not attend to the state token; the state token attends to
    everything. Context outputs then do not depend on ``q``, so for one (image, prompt) the
    context's per-layer keys/values and the sum of its final outputs are computed once,
    and each state pays only for its own token's path:
    ``mean = (sum of cached context outputs + state output) / (Ti + Tt' + 1)``
    (or, with ``readout="state"``, the state output alone).
    Training (:meth:`LacoNetwork.forward`) uses the equivalent attention mask, so training
    and cached inference compute the same function.

In both modes text padding is excluded from attention (as keys) and from the mean, so
padding tokens are exact no-ops and are trimmed before the transformer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from lapp_model.core.kinematics import KinematicChain, LinkPoints
from lapp_model.core.predictor import LacoLogits, LacoPredictor
from lapp_model.rgb.attention import TransformerBlock
from lapp_model.rgb.link_pixels import LinkPixelConfig, LinkPixelFeatures

__all__ = ["LacoNetwork", "LacoNetworkConfig"]


@dataclass(frozen=True)
class LacoNetworkConfig:
    """Sizes and modes of the LACO network; defaults are the paper's appendix table.

    ``image_token_dim``/``text_token_dim`` are the frozen encoders' widths (CLIP ViT-B/16:
    768; CLIP text: 512, MiniLM: 384). The public LACO config uses ``n_layers=2``.
    ``state_features="sincos"`` feeds ``[q, sin q, cos q]``: joints are angles, so the
    network sees the wrap-around of continuous joints; ``"kinematic"`` adds the link
    positions that ``kinematics`` (the robot's DH chain) gives for ``q``
    (:mod:`lapp_model.core.kinematics`; not in the paper, which feeds joints only).
    ``link_pixels`` (needs ``kinematic`` features and ``context_cached`` attention) adds
    to the state token the context's image features read at the link points' pixels
    through the known camera (:mod:`lapp_model.rgb.link_pixels`; not in the paper).
    ``use_language=False`` is the no-language baseline: no text tokens at all.
    ``use_image=False`` is the blind baseline: the image tokens are never read, one learned
    token (the image type embedding) stands in for them, so the network sees the prompt and
    the state only (Table 1's "blind network"; ``benchmarks/laco_ceiling.py`` zeroes the
    tokens instead, which is the same function up to a constant the network learns away).
    ``readout="mean"`` feeds the heads the mean of the output tokens (the paper);
    ``"state"`` feeds them the state token's output alone. With ``context_cached``
    attention the context outputs do not depend on ``q``, so in the mean the state's
    share is one token in ~Ti + Tt: the heads then mostly see a per-context constant, and
    training is slow to find the state; the state readout has no such dilution.
    """

    image_token_dim: int = 768
    text_token_dim: int = 512
    d_model: int = 768
    n_layers: int = 4
    n_heads: int = 16
    mlp_ratio: float = 4.0
    dropout: float = 0.0
    state_hidden: tuple[int, ...] = (4096, 4096, 4096)
    head_hidden: tuple[int, ...] = (512, 256)
    attention: Literal["full", "context_cached"] = "context_cached"
    readout: Literal["mean", "state"] = "mean"
    state_features: Literal["raw", "sincos", "kinematic"] = "sincos"
    kinematics: KinematicChain | None = None
    link_pixels: LinkPixelConfig | None = None
    use_language: bool = True
    use_image: bool = True
    state_dim: int = 7

    def __post_init__(self) -> None:
        for name in ("image_token_dim", "text_token_dim", "d_model", "n_layers", "n_heads", "state_dim"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"LacoNetworkConfig.{name} must be >= 1; got {getattr(self, name)}")
        if self.d_model % self.n_heads:
            raise ValueError(f"LacoNetworkConfig.d_model ({self.d_model}) must be divisible by n_heads "
                             f"({self.n_heads})")
        if self.readout not in ("mean", "state"):
            raise ValueError(f"LacoNetworkConfig.readout must be 'mean' or 'state'; got {self.readout!r}")
        if self.attention not in ("full", "context_cached"):
            raise ValueError(f"LacoNetworkConfig.attention must be 'full' or 'context_cached'; got {self.attention!r}")
        if self.state_features not in ("raw", "sincos", "kinematic"):
            raise ValueError(f"LacoNetworkConfig.state_features must be 'raw', 'sincos' or 'kinematic'; got "
                             f"{self.state_features!r}")
        if isinstance(self.kinematics, dict):  # from YAML / JSON
            object.__setattr__(self, "kinematics", KinematicChain(**self.kinematics))
        if (self.state_features == "kinematic") != (self.kinematics is not None):
            raise ValueError("LacoNetworkConfig: state_features='kinematic' needs `kinematics` (the robot's DH "
                             "chain) and `kinematics` is only used with state_features='kinematic'")
        if isinstance(self.link_pixels, dict):
            object.__setattr__(self, "link_pixels", LinkPixelConfig(**self.link_pixels))
        if self.link_pixels is not None and not self.use_image:
            raise ValueError("LacoNetworkConfig.link_pixels reads the image's features; a blind network "
                             "(use_image=False) has none")
        if self.link_pixels is not None and (self.state_features != "kinematic" or self.attention != "context_cached"):
            raise ValueError("LacoNetworkConfig.link_pixels needs state_features='kinematic' (the link points) and "
                             "attention='context_cached' (it reads the context's final image outputs)")
        if self.kinematics is not None and self.kinematics.n_joints != self.state_dim:
            raise ValueError(f"LacoNetworkConfig.kinematics has {self.kinematics.n_joints} joints but state_dim is "
                             f"{self.state_dim}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"LacoNetworkConfig.dropout must be in [0, 1); got {self.dropout}")
        if self.mlp_ratio <= 0:
            raise ValueError(f"LacoNetworkConfig.mlp_ratio must be > 0; got {self.mlp_ratio}")
        # tuples, also when built from YAML/JSON lists, so the config stays hashable
        object.__setattr__(self, "state_hidden", tuple(int(h) for h in self.state_hidden))
        object.__setattr__(self, "head_hidden", tuple(int(h) for h in self.head_hidden))
        if any(h < 1 for h in self.state_hidden + self.head_hidden):
            raise ValueError("LacoNetworkConfig.state_hidden/head_hidden entries must be >= 1")


def _mlp(sizes: Sequence[int]) -> nn.Sequential:
    """Linear layers with GELU between them (none after the last): smooth in the input,
    which the gradient-based planner linearises."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.GELU())
    return nn.Sequential(*layers)


class StateEncoder(nn.Module):
    """``q`` (..., state_dim) -> one state token (..., d_model) through the state MLP, plus,
    with ``link_pixels``, the image features at the link points (``fmap`` from
    :meth:`LinkPixelFeatures.feature_map`; ``q`` then ``(B, K, state_dim)`` for ``B`` maps)."""

    def __init__(self, cfg: LacoNetworkConfig) -> None:
        super().__init__()
        self.features = cfg.state_features
        self.link_points = LinkPoints(cfg.kinematics) if cfg.kinematics is not None else None
        n_in = cfg.state_dim * (1 if cfg.state_features == "raw" else 3)
        if self.link_points is not None:
            n_in += 3 * cfg.kinematics.n_points
        self.mlp = _mlp((n_in, *cfg.state_hidden, cfg.d_model))
        self.link_pixels = LinkPixelFeatures(cfg.link_pixels, cfg.d_model) if cfg.link_pixels is not None else None

    def forward(self, q: torch.Tensor, fmap: torch.Tensor | None = None) -> torch.Tensor:
        features = [q]
        if self.features != "raw":
            features += [torch.sin(q), torch.cos(q)]
        points = self.link_points(q) if self.link_points is not None else None
        if points is not None:
            features.append(points)
        token = self.mlp(torch.cat(features, dim=-1))
        if self.link_pixels is None:
            return token
        if fmap is None:
            raise ValueError("StateEncoder: a link_pixels network needs the context's feature map")
        return token + self.link_pixels(fmap, points.unflatten(-1, (-1, 3)))


class LacoNetwork(nn.Module):
    """The LACO network (see the module docstring for the sequence and the two modes)."""

    IMAGE, STATE, TEXT = 0, 1, 2  # rows of ``type_embed``

    def __init__(self, cfg: LacoNetworkConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or LacoNetworkConfig()
        self.image_proj = nn.Linear(cfg.image_token_dim, cfg.d_model) if cfg.use_image else None
        self.text_proj = nn.Linear(cfg.text_token_dim, cfg.d_model) if cfg.use_language else None
        self.type_embed = nn.Parameter(torch.randn(3 if cfg.use_language else 2, cfg.d_model) * 0.02)
        self.state_encoder = StateEncoder(cfg)
        self.blocks = nn.ModuleList(TransformerBlock(cfg.d_model, cfg.n_heads, cfg.mlp_ratio, cfg.dropout)
                                    for _ in range(cfg.n_layers))
        self.final_norm = nn.LayerNorm(cfg.d_model)
        self.head_l = _mlp((cfg.d_model, *cfg.head_hidden, 1))
        self.head_aux = _mlp((cfg.d_model, *cfg.head_hidden, 1))

    # -- pieces shared by training and the predictors ------------------------------------------------

    @property
    def _dtype(self) -> torch.dtype:
        return self.type_embed.dtype

    @property
    def _device(self) -> torch.device:
        return self.type_embed.device

    def _check_tokens(self, image_tokens: torch.Tensor, text_tokens: torch.Tensor | None,
                      text_mask: torch.Tensor | None, where: str) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Validate batched ``(B, T, D)`` tokens; returns text tokens/mask (``None`` without language)."""
        cfg = self.cfg
        if image_tokens.ndim != 3 or image_tokens.shape[-1] != cfg.image_token_dim or image_tokens.shape[1] < 1:
            raise ValueError(f"{where}: image_tokens must have shape (B, Ti>=1, {cfg.image_token_dim}); got "
                             f"{tuple(image_tokens.shape)}")
        if not cfg.use_language:
            return None, None  # the no-language baseline ignores any text it is given
        if text_tokens is None or text_mask is None:
            raise ValueError(f"{where}: this network uses language (use_language=True): pass text_tokens and "
                             f"text_mask")
        b = image_tokens.shape[0]
        if text_tokens.ndim != 3 or text_tokens.shape[0] != b or text_tokens.shape[-1] != cfg.text_token_dim:
            raise ValueError(f"{where}: text_tokens must have shape ({b}, Tt, {cfg.text_token_dim}); got "
                             f"{tuple(text_tokens.shape)}")
        if text_mask.shape != text_tokens.shape[:2]:
            raise ValueError(f"{where}: text_mask must have shape {tuple(text_tokens.shape[:2])} (True = real "
                             f"token, False = padding); got {tuple(text_mask.shape)}")
        if text_mask.dtype != torch.bool:
            if text_mask.is_floating_point() or text_mask.is_complex():
                raise ValueError(f"{where}: text_mask must be bool (or 0/1 integers); got {text_mask.dtype}")
            text_mask = text_mask != 0
        return text_tokens, text_mask

    def _embed_context(self, image_tokens: torch.Tensor, text_tokens: torch.Tensor | None,
                       text_mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Projected, type-embedded context ``(B, Tc, d)`` and its key-validity ``(B, Tc)``
        (``None`` = all valid). Text columns past the batch's last real token are trimmed:
        masked keys that no output averages are exact no-ops."""
        if self.image_proj is None:  # blind: one learned token in place of the image, whatever it shows
            x = self.type_embed[self.IMAGE].expand(image_tokens.shape[0], 1, -1)
        else:
            x = self.image_proj(image_tokens.to(self._dtype)) + self.type_embed[self.IMAGE]
        if text_tokens is None or text_mask is None:
            return x, None
        cols = torch.nonzero(text_mask.any(0)).flatten()
        keep = int(cols[-1]) + 1 if len(cols) else 0
        text_tokens, text_mask = text_tokens[:, :keep], text_mask[:, :keep]
        if keep == 0:
            return x, None
        t = self.text_proj(text_tokens.to(self._dtype)) + self.type_embed[self.TEXT]
        valid = torch.cat([torch.ones(x.shape[:2], dtype=torch.bool, device=x.device), text_mask], dim=1)
        return torch.cat([x, t], dim=1), (None if bool(text_mask.all()) else valid)

    def _state_token(self, q: torch.Tensor, fmap: torch.Tensor | None = None) -> torch.Tensor:
        return self.state_encoder(q, fmap) + self.type_embed[self.STATE]

    def _feature_map(self, context_outputs: torch.Tensor, n_image: int) -> torch.Tensor | None:
        """The link-pixel feature map from the context's final outputs ``(B, Tc, d)``, whose
        first ``n_image`` tokens are the image's (``None`` without ``link_pixels``)."""
        pixels = self.state_encoder.link_pixels
        return None if pixels is None else pixels.feature_map(context_outputs[:, :n_image])

    def _grouped_logits(self, x: torch.Tensor, valid: torch.Tensor | None, q: torch.Tensor,
                        n_image: int) -> LacoLogits:
        """Embedded context ``(G, Tc, d)`` and states ``(G, K, state_dim)`` -> ``(G, K)`` logits:
        the context through every layer once (its keys/values kept), then the states."""
        kv = []
        for block in self.blocks:
            x, k, v = block.context_forward(x, valid)
            kv.append((k, v))
        s = self._state_token(q, self._feature_map(x, n_image))  # (G, K, d)
        for block, (k, v) in zip(self.blocks, kv):
            s = block.state_forward(s, k, v, valid)
        ctx_sum, n_ctx = _valid_sum(x, valid)  # (G, d), (G, 1) or an int
        n_tokens = n_ctx + 1 if valid is None else n_ctx.unsqueeze(1) + 1
        return self._readout(s, ctx_sum.unsqueeze(1) + s, n_tokens)

    def _readout(self, state: torch.Tensor, token_sum: torch.Tensor, n_tokens: torch.Tensor | int) -> LacoLogits:
        """The heads on the pooled outputs: the one readout of :meth:`forward`,
        :meth:`forward_grouped` and the cached predictor, so the three compute one function.

        ``state`` is the state token's final output ``(..., d)``; ``token_sum`` is the sum of
        every valid token's output (context and state) and ``n_tokens`` their number,
        broadcastable against it. ``readout="state"`` reads ``state`` alone; ``"mean"`` reads
        ``token_sum / n_tokens``, the mean over every valid token.
        """
        pooled = state if self.cfg.readout == "state" else token_sum / n_tokens
        pooled = self.final_norm(pooled)
        return LacoLogits(y_l=self.head_l(pooled).squeeze(-1), y=self.head_aux(pooled).squeeze(-1))

    def _forward_tokens(self, image_tokens: torch.Tensor, text_tokens: torch.Tensor | None,
                        text_mask: torch.Tensor | None, q: torch.Tensor, dropout_active: bool) -> LacoLogits:
        """The masked whole-sequence forward (inputs already validated)."""
        ctx, ctx_valid = self._embed_context(image_tokens, text_tokens, text_mask)
        if self.cfg.link_pixels is not None:  # the state token reads the context's outputs: two passes
            logits = self._grouped_logits(ctx, ctx_valid, q.unsqueeze(1), image_tokens.shape[1])
            return LacoLogits(y_l=logits.y_l.squeeze(1), y=logits.y.squeeze(1))
        b, tc, _ = ctx.shape
        x = torch.cat([ctx, self._state_token(q).unsqueeze(1)], dim=1)  # (B, Tc+1, d)
        t = tc + 1
        valid = None
        if ctx_valid is not None:
            valid = torch.cat([ctx_valid, torch.ones(b, 1, dtype=torch.bool, device=x.device)], dim=1)
        # boolean masks, True = the query (row) may attend to the key (column), broadcast
        # to (B, H, T, T): padding keys are hidden from every query
        mask = None if valid is None else valid[:, None, None, :]
        if self.cfg.attention == "context_cached":
            allowed = torch.ones(t, t, dtype=torch.bool, device=x.device)
            allowed[:tc, tc:] = False  # context queries never see the state key
            mask = allowed if mask is None else allowed & mask
        for block in self.blocks:
            x = block(x, mask, dropout_active)
        return self._readout(x[:, -1], *_valid_sum(x, valid))

    # -- public API ----------------------------------------------------------------------

    def forward(self, image_tokens: torch.Tensor, text_tokens: torch.Tensor | None,
                text_mask: torch.Tensor | None, q: torch.Tensor) -> LacoLogits:
        """Training path: one (image, prompt, state) per row.

        Args:
            image_tokens: ``(B, Ti, image_token_dim)``.
            text_tokens: ``(B, Tt, text_token_dim)``; ignored (may be ``None``) when
                ``use_language=False``.
            text_mask: ``(B, Tt)`` bool, ``True`` = real token; padding is excluded from
                attention and from the mean.
            q: ``(B, state_dim)`` configurations.

        In ``context_cached`` mode the attention mask blocks context -> state attention, so
        this is the same function that :meth:`condition`'s cached predictor evaluates.
        """
        text_tokens, text_mask = self._check_tokens(image_tokens, text_tokens, text_mask, "LacoNetwork.forward")
        if q.shape != (image_tokens.shape[0], self.cfg.state_dim):
            raise ValueError(f"LacoNetwork.forward: q must have shape ({image_tokens.shape[0]}, "
                             f"{self.cfg.state_dim}); got {tuple(q.shape)}")
        return self._forward_tokens(image_tokens, text_tokens, text_mask, q.to(self._dtype),
                                    dropout_active=self.training and self.cfg.dropout > 0)

    def forward_grouped(self, image_tokens: torch.Tensor, text_tokens: torch.Tensor | None,
                        text_mask: torch.Tensor | None, q: torch.Tensor) -> LacoLogits:
        """Training path for ``context_cached`` networks: ``K`` states per (image, prompt).

        Every row of a scene's samples shares its context, and in ``context_cached`` mode the
        context does not depend on the state, so it is computed once per group and each
        state pays only for its own token (the cached predictor's arithmetic, batched over
        groups). Per state this is the function :meth:`forward` computes (tests check it).

        Args:
            image_tokens: ``(G, Ti, image_token_dim)``.
            text_tokens, text_mask: ``(G, Tt, text_token_dim)`` and ``(G, Tt)``, as in
                :meth:`forward` (ignored without language).
            q: ``(G, K, state_dim)``; pad groups with fewer states with any finite values
                and ignore those logits.

        Returns:
            logits of shape ``(G, K)``.
        """
        if self.cfg.attention != "context_cached":
            raise ValueError("LacoNetwork.forward_grouped needs attention='context_cached' (a 'full' network's "
                             "context depends on the state; use forward)")
        if self.training and self.cfg.dropout > 0:
            raise ValueError("LacoNetwork.forward_grouped applies no dropout; train networks with dropout > 0 "
                             "through forward")
        text_tokens, text_mask = self._check_tokens(image_tokens, text_tokens, text_mask,
                                                    "LacoNetwork.forward_grouped")
        g = image_tokens.shape[0]
        if q.ndim != 3 or q.shape[0] != g or q.shape[-1] != self.cfg.state_dim:
            raise ValueError(f"LacoNetwork.forward_grouped: q must have shape ({g}, K, {self.cfg.state_dim}); got "
                             f"{tuple(q.shape)}")
        x, valid = self._embed_context(image_tokens, text_tokens, text_mask)
        return self._grouped_logits(x, valid, q.to(self._dtype), image_tokens.shape[1])

    def condition(self, image_tokens: torch.Tensor, text_tokens: torch.Tensor | None = None,
                  text_mask: torch.Tensor | None = None, *, chunk_size: int | None = None) -> LacoPredictor:
        """A predictor for one (image, prompt) that many configurations are then queried against.

        Args:
            image_tokens: ``(Ti, Di)`` or ``(1, Ti, Di)``.
            text_tokens: ``(Tt, Dt)`` or ``(1, Tt, Dt)`` (ignored without language).
            text_mask: ``(Tt,)`` or ``(1, Tt)``.
            chunk_size: states per network call (``None`` = a whole query batch at once).
                ``chunk_size=1`` on a ``full`` network is what the public planner does:
                one state per call.

        ``context_cached`` networks get the cached predictor (context computed here, once);
        ``full`` networks get one that recomputes the whole sequence for every state (B
        copies of the context per call). Predictors never apply dropout, whatever
        ``self.training`` says. They read the weights as they are; the cached one also
        holds context keys/values computed now, so condition again after changing weights.
        """
        image_tokens = _unbatch(image_tokens, 2, "image_tokens")
        if self.cfg.use_language:
            if text_tokens is None or text_mask is None:
                raise ValueError("LacoNetwork.condition: this network uses language (use_language=True): pass "
                                 "text_tokens and text_mask")
            text_tokens = _unbatch(text_tokens, 2, "text_tokens")
            text_mask = _unbatch(text_mask, 1, "text_mask")
        image_tokens = image_tokens.to(self._device)
        if text_tokens is not None and text_mask is not None:
            text_tokens, text_mask = text_tokens.to(self._device), text_mask.to(self._device)
        text_tokens, text_mask = self._check_tokens(image_tokens, text_tokens, text_mask, "LacoNetwork.condition")
        if chunk_size is not None and chunk_size < 1:
            raise ValueError(f"LacoNetwork.condition: chunk_size must be >= 1 or None; got {chunk_size}")
        if self.cfg.attention == "context_cached":
            return _CachedPredictor(self, image_tokens, text_tokens, text_mask, chunk_size)
        return _FullPredictor(self, image_tokens, text_tokens, text_mask, chunk_size)


def _valid_sum(x: torch.Tensor, valid: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | int]:
    """Token outputs ``(B, T, d)`` -> the sum of the valid ones ``(B, d)`` and their number (an
    int, or ``(B, 1)`` when ``valid`` ``(B, T)`` masks padding): what the mean readout needs."""
    if valid is None:
        return x.sum(dim=1), x.shape[1]
    w = valid.to(x.dtype).unsqueeze(-1)
    return (x * w).sum(dim=1), w.sum(dim=1)


def _unbatch(x: torch.Tensor, ndim: int, name: str) -> torch.Tensor:
    """``(...)`` or ``(1, ...)`` -> ``(1, ...)``: a predictor is for exactly one (image, prompt)."""
    x = torch.as_tensor(x)
    if x.ndim == ndim:
        return x.unsqueeze(0)
    if x.ndim == ndim + 1 and x.shape[0] == 1:
        return x
    raise ValueError(f"LacoNetwork.condition: {name} must be one example, {ndim}-D or (1, ...); got shape "
                     f"{tuple(x.shape)} (condition once per (image, prompt))")


class _CachedPredictor(LacoPredictor):
    """``context_cached``: per-layer context K/V and the context's output sum, computed once."""

    def __init__(self, network: LacoNetwork, image_tokens: torch.Tensor, text_tokens: torch.Tensor | None,
                 text_mask: torch.Tensor | None, chunk_size: int | None) -> None:
        super().__init__(network, chunk_size)
        with torch.no_grad():  # not inference_mode: these tensors are saved by prob_and_grad's graph
            ctx, _ = network._embed_context(
                image_tokens, None if text_tokens is None else text_tokens[:, text_mask[0]],
                None if text_mask is None else text_mask[:, text_mask[0]])
            x = ctx[0]  # (Tc, d): image + real text tokens only
            self._kv: list[tuple[torch.Tensor, torch.Tensor]] = []
            for block in network.blocks:
                x, k, v = block.context_forward(x)
                self._kv.append((k, v))
            self._ctx_sum = x.sum(dim=0)  # (d,): the context's share of every state's mean
            self._fmap = network._feature_map(x[None], image_tokens.shape[1])  # (1, F, g, g) or None
        self.n_tokens = x.shape[0] + 1  # tokens averaged: context + the state

    def _logits(self, q: torch.Tensor) -> LacoLogits:
        net = self.network
        s = net._state_token(q) if self._fmap is None else net._state_token(q[None], self._fmap)[0]
        for block, (k, v) in zip(net.blocks, self._kv):
            s = block.state_forward(s, k, v)
        return net._readout(s, self._ctx_sum + s, self.n_tokens)


class _FullPredictor(LacoPredictor):
    """``full``: the whole sequence per state (``B`` copies of the context per call)."""

    def __init__(self, network: LacoNetwork, image_tokens: torch.Tensor, text_tokens: torch.Tensor | None,
                 text_mask: torch.Tensor | None, chunk_size: int | None) -> None:
        super().__init__(network, chunk_size)
        self._image, self._text, self._mask = image_tokens, text_tokens, text_mask

    def _logits(self, q: torch.Tensor) -> LacoLogits:
        b = len(q)
        text = None if self._text is None else self._text.expand(b, -1, -1)
        mask = None if self._mask is None else self._mask.expand(b, -1)
        return self.network._forward_tokens(self._image.expand(b, -1, -1), text, mask, q, dropout_active=False)
