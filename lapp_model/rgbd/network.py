"""The RGB-D LACO network: scene points + prompt tokens -> which points the arm may touch,
then the arm's link points against them -> ``y_l`` and ``y``.

Why this shape. The labels are a question of centimetres between the links and the objects,
and of which objects the prompt names. A from-scratch image tower on a few hundred frames
recovers neither (the RGB profile scores what a blind network scores). An aligned depth
image already holds the geometry: a non-learned check of the arm against one frame's points
reaches 97-99 % when it is told which points belong to an allowed object. So the network
learns the part that needs learning, *grounding*, and keeps the geometry explicit, as the
point-cloud collision networks do (SceneCollisionNet and CabiNet voxelise scene points and
query them with the robot's geometry; point transformers aggregate neighbourhoods):

1. **Point encoder** (per frame, once): each obstacle point of
   :mod:`lapp_model.rgbd.scene_points` (position in the base frame, height above the table, mean
   colour) is embedded, then ``point_layers`` EdgeConv layers aggregate its ``neighbours``
   nearest points (relative positions and features), so a point's feature describes the
   local shape and colour of the surface it lies on.
2. **Grounding** (per frame and prompt, once): the point features attend to each other
   (what object a point lies on), and two per-point logits come out: ``obstacle`` (the point
   is on an object, not table noise or a leftover) and ``allowed`` (on an object the prompt
   allows). ``grounding`` says how the prompt enters:

   - ``phrase_similarity`` (the default): the text encoder gives one unit sentence embedding
     per phrase of the prompt (``TextEncoderSpec.granularity="phrases"``). Each point, after
     a second attention over the frame's points (so the points of one object agree), is
     mapped to a unit vector in that sentence space, and ``allowed`` is a learned affine map
     of its best cosine similarity to any phrase. The prompt thus enters only through
     similarities in the text model's own space, where a synonym or a description lies near
     the name (what CLIP-style zero-shot classifiers and OpenScene's distilled point features
     rely on): a phrase never seen in training still grounds if its meaning is near a seen
     one, and a prompt naming nothing in the scene allows nothing. Training aligns the point
     vectors with their category names' embeddings (``LacoTrainingModule.category_weight``) and
     their colour with the name against the name's other colours (``colour_weight``).
   - ``cross_attention``: the points attend to the prompt's word tokens and a learned "no
     word matches" token, then to each other again.
 The simulator's mask supervises both during training
   (``point_targets``); it is never an input. A point's weights are then
   ``w_y = p(obstacle)`` and ``w_y_l = p(obstacle) * (1 - p(allowed))``.
3. **Collision head** (per state): the configuration's link points (the DH chain of
   :mod:`lapp_model.core.kinematics`, with points between the frames) are compared
   with every weighted point: for each link point and each radius ``r`` of ``radii``, a
   soft count ``sum_i w_i sigmoid((r - |l - p_i|) / softness)``. The counts (for ``w_y_l``
   and ``w_y``), the link point's height above the table and which link point it is go
   through an MLP shared by all link points; the link points' logits are combined by a
   log-sum-exp (a soft "any link collides").

Conditioning computes steps 1-2 once; a state pays only for step 3, which is a few
thousand distances, so ``prob_and_grad`` stays batched and cheap, and its gradient flows
through the distances into the DH chain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from lapp_model.core.kinematics import KinematicChain, LinkPoints
from lapp_model.core.predictor import LacoLogits, LacoPredictor
from lapp_model.rgbd.fast_query import FastPrediction
from lapp_model.rgbd.scene_points import ScenePointsConfig

__all__ = ["FrameEncoding", "PointLogits", "RgbdLacoNetwork", "RgbdNetworkConfig", "SceneContext"]

XARM7_CHAIN = KinematicChain(
    d=(0.267, 0.0, 0.293, 0.0, 0.3425, 0.0, 0.097), a=(0.0, 0.0, 0.0, 0.0525, 0.0775, 0.0, 0.076),
    alpha=(0.0, -math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2),
    tool_length=0.12, subdivisions=4)
"""The xArm7's modified-DH table (a test checks it against ``lapp_sim``'s robot)."""


@dataclass(frozen=True)
class RgbdNetworkConfig:
    """Sizes of the RGB-D network (module docstring); lengths in metres."""

    text_token_dim: int = 384
    d_point: int = 64
    neighbours: int = 10
    point_layers: int = 2
    n_heads: int = 4
    radii: tuple[float, ...] = (0.02, 0.035, 0.05, 0.07, 0.09, 0.12, 0.16)
    softness: float = 0.008
    near_points: int | None = None
    """Each link point counts only its ``near_points`` nearest scene points (None: all of them), in
    a frame of over twice as many points (training's padded 384; a conditioned frame keeps only the
    points that count, ~100, where choosing them costs more than it saves).
    A point past ``radii[-1] + 6 * softness`` (21 cm) adds under 0.002 to any count, and a link point
    has a few dozen points that near; so the nearest ones keep the counts, and the proximities,
    the largest tensor of a state (``radii`` x states x link points x points), shrink by
    points / ``near_points``: the CPU profile's training step is ~30 % faster at 96 of 384."""
    head_hidden: tuple[int, ...] = (128, 64)
    use_language: bool = True
    """False: the no-language baseline (no text tokens; ``allowed`` is never predicted)."""
    grounding: Literal["phrase_similarity", "cross_attention"] = "phrase_similarity"
    """How the prompt enters (module docstring); ``phrase_similarity`` needs phrase tokens."""
    match_scale: float = 10.0
    """Initial slope of ``allowed`` in the best cosine similarity (``phrase_similarity``)."""
    match_threshold: float = 0.7
    """Initial cosine similarity at which ``allowed`` is 0.5 (learned from there)."""
    phrase_thresholds: bool = False
    """``phrase_similarity``: each phrase's own threshold, ``match_threshold`` plus a learned linear
    function of its (snapped) embedding, zero at the start. Why: a point must match "chair" and
    "red chair" but not "blue chair", and MiniLM puts the coloured phrases nearer each other (0.76)
    than one global threshold can separate while the bare name still matches."""
    anchor_phrases: tuple[str, ...] = ()
    """``phrase_similarity``: the training vocabulary (each training category's name, alone and
    with each colour of its palette), set by training and exported. A prompt's phrase is re-expressed
    as a softmax mixture of these phrases' embeddings (:meth:`RgbdLacoNetwork.snap`); () = as is."""
    anchor_temperature: float = 60.0
    """Inverse temperature of that mixture (cosine similarity units). Measured on the default
    dataset's test prompts with one trained model: 30 / 60 gave synonyms 94.7 / 94.9 %,
    descriptions 91.6 / 92.5 %, colour 86.7 / 87.0 %, default prompts unchanged (95.2 %)."""
    kinematics: KinematicChain = field(default_factory=lambda: XARM7_CHAIN)
    points: ScenePointsConfig = field(default_factory=ScenePointsConfig)
    state_dim: int = 7


@dataclass
class SceneContext:
    """What conditioning keeps for one (frame, prompt): the points and their weights."""

    xyz: torch.Tensor
    """(B, N, 3) obstacle points."""
    w_y_l: torch.Tensor
    """(B, N) how much touching each point counts for ``y_l`` (0 for padding)."""
    w_y: torch.Tensor
    """(B, N) the same for ``y``."""
    table_height: torch.Tensor
    """(B,)"""


@dataclass
class PointLogits:
    """Per-point grounding logits, (B, N) each."""

    obstacle: torch.Tensor
    allowed: torch.Tensor


def _mlp(sizes: list[int], last_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_activation:
            layers.append(nn.GELU())
    return nn.Sequential(*layers)


def _neighbours(xyz: torch.Tensor, valid: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, k) indices of each point's nearest valid points (itself first)."""
    with torch.no_grad():
        d = torch.cdist(xyz, xyz)
        d = d.masked_fill(~valid[:, None, :], float("inf"))
        return d.topk(min(k, xyz.shape[1]), dim=-1, largest=False).indices


class EdgeConv(nn.Module):
    """``f_i <- f_i + max_j MLP([f_i, f_j - f_i, p_j - p_i])`` over each point's neighbours.

    The first layer is linear, so it splits into a per-point part ``A f_i + B f_j`` (computed
    once per point, then gathered) and a per-edge part ``C (p_j - p_i)``: the edges pay for
    one 3-wide product instead of a ``2 d + 3``-wide one.
    """

    def __init__(self, d: int) -> None:
        super().__init__()
        self.own = nn.Linear(d, d)
        self.other = nn.Linear(d, d, bias=False)
        self.offset = nn.Linear(3, d, bias=False)
        self.out = nn.Linear(d, d)
        self.norm = nn.LayerNorm(d)

    def forward(self, f: torch.Tensor, xyz: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        b, n, k = index.shape
        flat = index.reshape(b, n * k)
        other = torch.gather(self.other(f), 1, flat[..., None].expand(-1, -1, f.shape[-1])).reshape(b, n, k, -1)
        pj = torch.gather(xyz, 1, flat[..., None].expand(-1, -1, 3)).reshape(b, n, k, 3)
        own = self.own(f) - self.other(f)
        edge = F.gelu(own[:, :, None] + other + self.offset((pj - xyz[:, :, None]) / 0.05))
        return self.norm(f + self.out(edge.max(dim=2).values))


class RgbdLacoNetwork(nn.Module):
    def __init__(self, cfg: RgbdNetworkConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_point
        self.point_in = _mlp([3 + 1 + 3, d, d])
        self.edges = nn.ModuleList(EdgeConv(d) for _ in range(cfg.point_layers))
        self.object_attn = nn.MultiheadAttention(d, cfg.n_heads, batch_first=True)
        self.object_norm = nn.LayerNorm(d)
        if cfg.grounding not in ("phrase_similarity", "cross_attention"):
            raise ValueError(f"RgbdNetworkConfig.grounding: {cfg.grounding!r} is not phrase_similarity or "
                             f"cross_attention")
        self.by_similarity = cfg.use_language and cfg.grounding == "phrase_similarity"
        if self.by_similarity:
            self.text_space = nn.Linear(d, cfg.text_token_dim)
            # the anchor phrases' embeddings: a function of the config and the frozen text encoder,
            # so not part of the weights (RgbdLacoModel.set_anchor_phrases computes them)
            self.register_buffer("anchors", torch.zeros(0, cfg.text_token_dim), persistent=False)
            # the same phrases in the text encoder's wording of a prompt (its phrase_template): what a
            # prompt's phrase is compared with; ``anchors`` (the bare phrases) are what it becomes
            self.register_buffer("anchor_keys", torch.zeros(0, cfg.text_token_dim), persistent=False)
            self.match_scale = nn.Parameter(torch.tensor(float(cfg.match_scale)))
            self.match_bias = nn.Parameter(torch.tensor(-cfg.match_scale * cfg.match_threshold))
            self.phrase_offset = None
            if cfg.phrase_thresholds:
                self.phrase_offset = nn.Linear(cfg.text_token_dim, 1)
                nn.init.zeros_(self.phrase_offset.weight)
                nn.init.zeros_(self.phrase_offset.bias)
        elif cfg.use_language:
            self.text_proj = nn.Linear(cfg.text_token_dim, d)
            self.no_match = nn.Parameter(torch.zeros(1, 1, d))
            self.cross = nn.MultiheadAttention(d, cfg.n_heads, batch_first=True)
            self.cross_norm = nn.LayerNorm(d)
        self.self_attn = nn.MultiheadAttention(d, cfg.n_heads, batch_first=True)
        self.self_norm = nn.LayerNorm(d)
        self.point_ff = _mlp([d, 2 * d, d])
        self.ff_norm = nn.LayerNorm(d)
        self.point_out = nn.Linear(d, 1 if self.by_similarity else 2)  # obstacle (, allowed)
        self.link_points = LinkPoints(cfg.kinematics)
        n_links = cfg.kinematics.n_points
        self.link_embed = nn.Parameter(torch.zeros(n_links, 8))
        self.head = _mlp([2 * len(cfg.radii) + 1 + 8, *cfg.head_hidden, 2])

    @property
    def _dtype(self) -> torch.dtype:
        return self.point_out.weight.dtype

    @property
    def _device(self) -> torch.device:
        return self.point_out.weight.device

    # -- steps 1-2: the context ---------------------------------------------------------------
    def encode_points(self, xyz: torch.Tensor, rgb: torch.Tensor, valid: torch.Tensor,
                      table_height: torch.Tensor) -> torch.Tensor:
        """(B, N, d) point features of each frame (independent of the prompt)."""
        height = xyz[..., 2:] - table_height[:, None, None]
        centred = xyz - torch.tensor([0.35, 0.0, 0.0], dtype=xyz.dtype, device=xyz.device)
        f = self.point_in(torch.cat([centred / 0.5, height / 0.2, rgb], dim=-1))
        index = _neighbours(xyz, valid, self.cfg.neighbours)
        for edge in self.edges:
            f = edge(f, xyz, index)
        return f

    def object_features(self, features: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Point features after one attention over the frame's points: what object a point lies on
        (independent of the prompt, so computed once per frame)."""
        keys_padding = self._keys_padding(valid)
        attended, _ = self.object_attn(features, features, features, key_padding_mask=keys_padding, need_weights=False)
        return self.object_norm(features + attended)

    @staticmethod
    def _keys_padding(valid: torch.Tensor) -> torch.Tensor:
        keys_padding = ~valid
        # a frame without any point: let its (padding) points attend to themselves, not to nothing
        empty = keys_padding.all(dim=1)
        if bool(empty.any()):
            keys_padding = keys_padding.clone()
            keys_padding[empty] = False
        return keys_padding

    def ground(self, features: torch.Tensor, valid: torch.Tensor, text_tokens: torch.Tensor | None,
               text_mask: torch.Tensor | None) -> PointLogits:
        """Per-point obstacle / allowed logits for each (frame, prompt) row; ``features`` are
        :meth:`object_features`."""
        self._check_tokens(text_tokens, text_mask)
        if self.refines_without_prompt:
            return self.ground_refined(self.refine(features, valid), text_tokens, text_mask)
        f = features
        t = self.text_proj(text_tokens.to(f.dtype))
        # a learned "no word matches me" key, so a point whose object the prompt does not
        # name has somewhere to attend (softmax attention must put its weight somewhere)
        t = torch.cat([self.no_match.expand(len(t), -1, -1), t], dim=1)
        mask = torch.cat([torch.ones_like(text_mask[:, :1]), text_mask], dim=1).bool()
        attended, _ = self.cross(f, t, t, key_padding_mask=~mask, need_weights=False)
        f = self.cross_norm(f + attended)
        out = self.point_out(self.refine(f, valid))
        return PointLogits(obstacle=out[..., 0], allowed=out[..., 1])

    @property
    def refines_without_prompt(self) -> bool:
        """Whether :meth:`refine` comes before the prompt enters (``phrase_similarity``, or no
        language), so that one frame's refined points serve every prompt."""
        return self.by_similarity or not self.cfg.use_language

    def _check_tokens(self, text_tokens: torch.Tensor | None, text_mask: torch.Tensor | None) -> None:
        if self.cfg.use_language and (text_tokens is None or text_mask is None):
            raise ValueError("RgbdLacoNetwork.ground: this network reads the prompt; text tokens are missing")

    def refine(self, f: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """A second attention over the frame's points and a feed-forward layer: the points of one
        object agree (with ``phrase_similarity`` this is independent of the prompt)."""
        attended, _ = self.self_attn(f, f, f, key_padding_mask=self._keys_padding(valid), need_weights=False)
        f = self.self_norm(f + attended)
        return self.ff_norm(f + self.point_ff(f))

    def ground_refined(self, refined: torch.Tensor, phrases: torch.Tensor | None,
                       phrase_mask: torch.Tensor | None) -> PointLogits:
        """The logits from :meth:`refine`'d points, when they do not depend on the prompt
        (:attr:`refines_without_prompt`), so a frame's can serve all of its prompts."""
        if not self.by_similarity:  # no language: nothing is ever allowed
            out = self.point_out(refined)
            return PointLogits(obstacle=out[..., 0], allowed=out[..., 1])
        return PointLogits(obstacle=self.point_out(refined)[..., 0],
                           allowed=self.phrase_match(self.point_text_embedding(refined), self.snap(phrases),
                                                     phrase_mask))

    def snap(self, phrases: torch.Tensor) -> torch.Tensor:
        """Each phrase embedding re-expressed as a mixture of the anchor phrases' embeddings, weighted
        by a softmax of its cosine similarity to each.

        Why: the point vectors are trained against the training vocabulary's phrases only, so the
        similarity of an unseen phrase to them is not calibrated: a synonym sits at cosine 0.6-0.8
        from its name, below the threshold that a colour ("red chair" / "blue chair", 0.8 apart)
        forces. The text model already knows which known phrases a new one is near (MiniLM puts
        31 of 33 training-class synonyms nearest their own name); the mixture carries that over, so
        "aircraft" is grounded as "airplane" is, and a name far from every anchor stays a blend
        that matches little. Padding rows give padding (the mask drops them).

        The weights compare the phrase with :attr:`anchor_keys`, the anchors worded as the prompt's
        phrases are (the text encoder's ``phrase_template``); the mixture is of the bare anchors, the
        space the points are aligned to, so a template moves which anchors a phrase means, never where
        a colour name lies."""
        if not self.by_similarity or self.anchors.shape[0] == 0:
            return phrases
        return F.normalize(self.anchor_weights(phrases) @ self.anchors.to(phrases.dtype), dim=-1)

    def anchor_weights(self, phrases: torch.Tensor) -> torch.Tensor:
        """(..., A) each phrase's softmax weights over the anchors (:meth:`snap`'s mixture)."""
        keys = (self.anchor_keys if self.anchor_keys.shape[0] else self.anchors).to(phrases.dtype)
        return torch.softmax(self.cfg.anchor_temperature * phrases @ keys.T, dim=-1)

    def set_anchors(self, embeddings: torch.Tensor, keys: torch.Tensor | None = None) -> None:
        """The anchor phrases' bare unit embeddings (A, text_token_dim) and, when the text encoder
        words phrases in a template, the same phrases so worded (``keys``; None: the bare ones)."""
        self.anchors = embeddings.detach().to(self.anchors.device, self.anchors.dtype)
        keys = embeddings[:0] if keys is None else keys
        if keys.shape[0] not in (0, embeddings.shape[0]):
            raise ValueError(f"RgbdLacoNetwork.set_anchors: {keys.shape[0]} keys for {embeddings.shape[0]} anchors")
        self.anchor_keys = keys.detach().to(self.anchors.device, self.anchors.dtype)

    def point_text_embedding(self, refined: torch.Tensor) -> torch.Tensor:
        """(B, N, text_token_dim) unit vectors of :meth:`refine`'d points in the sentence space."""
        return F.normalize(self.text_space(refined), dim=-1)

    def phrase_match(self, z: torch.Tensor, phrases: torch.Tensor, phrase_mask: torch.Tensor) -> torch.Tensor:
        """``allowed`` logits (B, N): an affine map of each point's best cosine similarity to a
        phrase; a prompt without phrases counts as similarity -1 (it allows nothing)."""
        phrases = phrases.to(z.dtype)
        sim = z @ phrases.transpose(1, 2)  # (B, N, P); the phrases are unit vectors
        if self.phrase_offset is not None:  # each phrase's threshold: sim - offset is compared with the global one
            sim = sim - self.phrase_offset(phrases).transpose(1, 2)
        best = sim.masked_fill(~phrase_mask.bool()[:, None, :], -1.0).max(dim=-1).values
        return self.match_scale * best + self.match_bias

    def context(self, xyz, valid, table_height, logits: PointLogits) -> SceneContext:
        obstacle = torch.sigmoid(logits.obstacle) * valid
        allowed = torch.sigmoid(logits.allowed) if self.cfg.use_language else torch.zeros_like(obstacle)
        return SceneContext(xyz=xyz, w_y_l=obstacle * (1.0 - allowed), w_y=obstacle, table_height=table_height)

    # -- step 3: the states --------------------------------------------------------------------
    def state_logits(self, ctx: SceneContext, q: torch.Tensor) -> LacoLogits:
        """Logits for states ``q`` (B, S, 7) against each row's context: (B, S) each."""
        b, s, _ = q.shape
        links = self.link_points(q.to(ctx.xyz.dtype)).reshape(b, s, -1, 3)  # (B, S, K, 3)
        k = links.shape[2]
        flat_links = links.reshape(b, s * k, 3)
        weights = torch.stack([ctx.w_y_l, ctx.w_y], dim=-1)  # (B, N, 2)
        # the proximities are a function of the states and the points only, so unless a gradient
        # w.r.t. either is asked for (planning's prob_and_grad), they are constants of the weights'
        # graph: computed without autograd, the step skips their backward and keeps one tensor
        geometry_grad = torch.is_grad_enabled() and (q.requires_grad or ctx.xyz.requires_grad)
        counts = self._counts(flat_links, ctx, weights, geometry_grad).reshape(b, s, k, -1)  # (B, S, K, 2R)
        height = links[..., 2:] - ctx.table_height[:, None, None, None]
        feats = torch.cat([torch.log1p(counts), height / 0.1,
                           self.link_embed[None, None].expand(b, s, -1, -1)], dim=-1)
        per_link = self.head(feats)  # (B, S, K, 2)
        logit = torch.logsumexp(per_link, dim=2) - math.log(k)
        return LacoLogits(y_l=logit[..., 0], y=logit[..., 1])

    def _counts(self, flat_links: torch.Tensor, ctx: SceneContext, weights: torch.Tensor,
                geometry_grad: bool) -> torch.Tensor:
        """(B, S*K, 2R) soft counts of weighted points within each radius of each link point,
        radius-major (``[r0: y_l, y; r1: y_l, y; ...]``)."""
        b, p = flat_links.shape[:2]
        radii = torch.tensor(self.cfg.radii, dtype=flat_links.dtype, device=flat_links.device)
        near = self.cfg.near_points
        if near is not None and 2 * near < ctx.xyz.shape[1]:
            # (with fewer points, choosing costs more than it saves: a conditioned frame keeps ~100)
            # choose each link point's nearest real points without autograd (padding, weight 0, never
            # displaces one), then differentiate only their distances: the (B, S*K, N) tensors carry no graph
            with torch.no_grad():
                index = torch.cdist(flat_links, ctx.xyz).masked_fill_(ctx.w_y[:, None, :] <= 0, float("inf")) \
                    .topk(near, dim=-1, largest=False, sorted=False).indices.reshape(b, p * near)
            near_weights = torch.gather(weights, 1, index[..., None].expand(-1, -1, 2)).reshape(b, p, near, 2)
            with torch.set_grad_enabled(geometry_grad):
                near_xyz = torch.gather(ctx.xyz, 1, index[..., None].expand(-1, -1, 3)).reshape(b, p, near, 3)
                dist = torch.linalg.vector_norm(near_xyz - flat_links[:, :, None], dim=-1)  # (B, S*K, near)
                # sigmoid((r - d) / s) as r / s - d / s: the division is paid on d, not R times
                proximity = (radii / self.cfg.softness)[:, None, None, None] - (dist / self.cfg.softness)[None]
                proximity = proximity.sigmoid() if geometry_grad else proximity.sigmoid_()
            counts = torch.einsum("rbpn,bpnc->bprc", proximity, near_weights)
        elif geometry_grad:
            dist = torch.cdist(flat_links, ctx.xyz) / self.cfg.softness  # (B, S*K, N), r / s - d / s as above
            # one radius at a time: the (B, S*K, N) proximity is the largest tensor, kept R times for autograd
            return torch.cat([torch.sigmoid(r - dist) @ weights for r in (radii / self.cfg.softness).tolist()],
                             dim=-1)
        else:
            with torch.no_grad():
                dist = torch.cdist(flat_links, ctx.xyz).div_(self.cfg.softness)[:, None]  # (B, 1, S*K, N)
                proximity = ((radii / self.cfg.softness)[None, :, None, None] - dist).sigmoid_()  # (B, R, S*K, N)
            counts = (proximity.reshape(b, -1, proximity.shape[-1]) @ weights).reshape(b, len(radii), p, 2) \
                .transpose(1, 2)
        return counts.reshape(b, p, -1)

    @torch.no_grad()
    def encode_frame(self, xyz: torch.Tensor, rgb: torch.Tensor, valid: torch.Tensor,
                     table_height: float) -> "FrameEncoding":
        """What conditioning computes from one frame's points (N, ...) alone: evaluate and planners
        that ask several prompts of one frame pay for it once (:meth:`condition_encoded`)."""
        xyz, rgb, valid = xyz[None].to(self._dtype), rgb[None].to(self._dtype), valid[None]
        height = torch.as_tensor([table_height], dtype=self._dtype)
        features = self.object_features(self.encode_points(xyz, rgb, valid, height), valid)
        if self.refines_without_prompt:
            features = self.refine(features, valid)
        return FrameEncoding(xyz=xyz, valid=valid, table_height=height, features=features)

    @torch.no_grad()
    def condition_encoded(self, frame: "FrameEncoding", text_tokens: torch.Tensor | None,
                          text_mask: torch.Tensor | None, chunk_size: int | None = None) -> "RgbdPredictor":
        """A predictor for an :meth:`encode_frame`'d frame and one prompt's tokens (T, D)."""
        tokens = None if text_tokens is None else text_tokens[None]
        mask = None if text_mask is None else text_mask[None]
        if self.refines_without_prompt:
            self._check_tokens(tokens, mask)
            logits = self.ground_refined(frame.features, tokens, mask)
        else:
            logits = self.ground(frame.features, frame.valid, tokens, mask)
        ctx = self.context(frame.xyz, frame.valid, frame.table_height, logits)
        keep = frame.valid[0] & (ctx.w_y[0] > 1e-3)  # points that count for nothing cost nothing
        ctx = SceneContext(ctx.xyz[:, keep], ctx.w_y_l[:, keep], ctx.w_y[:, keep], ctx.table_height)
        return RgbdPredictor(self, ctx, chunk_size)

    def condition(self, xyz: torch.Tensor, rgb: torch.Tensor, valid: torch.Tensor, table_height: float,
                  text_tokens: torch.Tensor | None, text_mask: torch.Tensor | None,
                  chunk_size: int | None = None) -> "RgbdPredictor":
        """A predictor for one frame's points (N, ...) and one prompt's tokens (T, D)."""
        return self.condition_encoded(self.encode_frame(xyz, rgb, valid, table_height), text_tokens, text_mask,
                                      chunk_size)


@dataclass
class FrameEncoding:
    """One frame's points through the prompt-independent layers (:meth:`RgbdLacoNetwork.encode_frame`)."""

    xyz: torch.Tensor
    """(1, N, 3)"""
    valid: torch.Tensor
    """(1, N)"""
    table_height: torch.Tensor
    """(1,)"""
    features: torch.Tensor
    """(1, N, d): refined when :attr:`RgbdLacoNetwork.refines_without_prompt`, else object features."""


class RgbdPredictor(FastPrediction, LacoPredictor):
    """The RGB-D network conditioned on one (frame, prompt): the weighted points are fixed. ``prob`` /
    ``prob_and_grad`` take :mod:`lapp_model.rgbd.fast_query` (within 1e-4, proven there); ``logits``,
    ``exact()`` keep :meth:`state_logits`."""

    def __init__(self, network: RgbdLacoNetwork, ctx: SceneContext, chunk_size: int | None, fast: bool = True):
        super().__init__(network, chunk_size)
        self.ctx = ctx
        self.use_fast = fast

    def _logits(self, q: torch.Tensor) -> LacoLogits:
        out = self.network.state_logits(self.ctx, q[None])
        return LacoLogits(y_l=out.y_l[0], y=out.y[0])

