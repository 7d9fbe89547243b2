"""The MDM denoiser p(M_d, d, c) (Tevet et al. 2023; RobotMDM Sec. 3): a transformer encoder that
predicts the clean motion M_0 from a noised motion M_d, the diffusion step d and a text embedding c.

Sequence (batch, 2 + n, d_model): [step token, text token, frame_1 .. frame_n]
- frame tokens: Linear(47 -> d_model) of the normalised noisy features;
- step token: sinusoidal embedding of d, then MLP (d_model -> d_model -> d_model, SiLU);
- text token: Linear(384 -> d_model) of the frozen sentence embedding, or a learned "no condition"
  token where the condition is dropped (classifier-free guidance, Ho & Salimans 2022);
- sinusoidal positional encoding added to every token; a key-padding mask hides padded frames
  (pre-LN encoder layers on ``F.scaled_dot_product_attention``: :class:`Encoder`, with the state-dict
  keys of ``nn.TransformerEncoder``, so checkpoints of either load into the other);
- output Linear(d_model -> 47) on the frame tokens = predicted x_0 (normalised), zero on padding.

Guided prediction (Ho & Salimans Eq. 6, written for x_0):  x0 = x0_u + s (x0_c - x0_u), with the
conditional and unconditional passes batched into one forward.

Features are normalised per column with the training set's mean and std (:class:`Normalizer`, kept as
buffers so they travel with the checkpoint). ``learn.training.EMA`` keeps the exponential moving average of the
weights that generation uses.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from robotmdm.learn.diffusion.text_encoder import EMBED_DIM
from robotmdm.learn.normalization import feature_std_floor, live_columns
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, MOTION_FPS, feature_columns


@dataclass
class MDMConfig:
    """Shape of the MDM denoiser (defaults: the shipped 4 x 256; :data:`PRESETS` has the paper's 8 x 512)."""

    feature_dim: int = FEATURE_DIM
    """Motion columns per frame (the (n, 47) representation)."""
    text_dim: int = EMBED_DIM
    """Width of the frozen sentence embedding."""
    d_model: int = 256
    """Transformer width."""
    num_layers: int = 4
    """Transformer encoder layers."""
    num_heads: int = 4
    """Attention heads."""
    ff_dim: int = 512
    """Hidden width of each layer's feed-forward block."""
    dropout: float = 0.1
    """Dropout in the transformer and on the positional encoding."""
    max_frames: int = 300
    """Longest motion [frames] (10 s at 30 fps)."""
    fps: float = MOTION_FPS
    """Frame rate of the motions the model is trained on [Hz]."""
    cond_drop_prob: float = 0.1
    """Probability of dropping the text condition in training (classifier-free guidance)."""

    @classmethod
    def from_dict(cls, d: dict) -> MDMConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"MDM config: unknown fields {unknown}")
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS: dict[str, MDMConfig] = {
    "shipped": MDMConfig(),
    "paper": MDMConfig(d_model=512, num_layers=8, num_heads=4, ff_dim=1024),
}
"""Named denoiser shapes: 'shipped' (checkpoints/mdm.pt, 4 layers x 256, ff 512) and 'paper' (MDM of
Tevet et al. 2023 as RobotMDM uses it: 8 layers x 512, ff 1024, 4 heads)."""


def sinusoidal_embedding(positions: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Transformer sinusoids (Vaswani et al. Sec. 3.5): [sin(p w_k), cos(p w_k)], w_k = max_period^(-2k/dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=positions.device) / half)
    args = positions.float()[..., None] * freqs
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[..., :1])], dim=-1)
    return emb


class Normalizer(nn.Module):
    """Per-column standardisation x_n = (x - mean) / std with the training set's statistics, under the
    shared rule of :mod:`robotmdm.learn.normalization` (std floored per column group; a column constant
    in training normalises to 0 and de-normalises to its constant; no clipping: the diffusion space must
    stay invertible)."""

    def __init__(self, dim: int = FEATURE_DIM):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, motions: list[np.ndarray], min_std: float | np.ndarray | None = None) -> Normalizer:
        """Mean and std over every valid frame of ``motions``; std >= ``min_std`` (None: the shared
        per-group floors, :func:`~robotmdm.learn.normalization.feature_std_floor`)."""
        x = np.concatenate([np.asarray(m, dtype=np.float64) for m in motions], axis=0)
        floor = feature_std_floor() if min_std is None else min_std
        self.mean.copy_(torch.from_numpy(x.mean(axis=0)).float())
        self.std.copy_(torch.from_numpy(np.maximum(x.std(axis=0), floor)).float())
        return self

    def _live(self) -> torch.Tensor:
        return live_columns(self.std) if self.std.shape[0] == FEATURE_DIM else torch.ones_like(self.std, dtype=bool)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return torch.where(self._live(), (x - self.mean) / self.std, torch.zeros_like(x))

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return torch.where(self._live(), x * self.std + self.mean, self.mean.expand_as(x))


CPU_BF16_ATTENTION_CHUNK = 2
"""Motions per score block of :func:`blocked_attention` (a block's scores are chunk x heads x L x L floats); blocks of
1-2 motions timed fastest or within the noise at batches 16 and 32 (docs/bench/mdm_attention_session38_cpu.json)."""


CPU_BF16_BLOCKED_ATTENTION = True
"""Route inference attention under CPU bfloat16 through :func:`blocked_attention` (False: PyTorch's fused kernel;
bench/mdm_attention_cpu.py times both)."""


def blocked_attention(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    attend: torch.Tensor | None,
    chunk: int = CPU_BF16_ATTENTION_CHUNK,
) -> torch.Tensor:
    """softmax(Q K^T / sqrt(d_h) + mask) V as two matmuls per block of ``chunk`` motions, the softmax in float32.

    q, k, v: (B, heads, L, d_h); attend: (B, 1, 1, L) bool, True on keys that may be attended (None: all). The
    inference path of bfloat16 on the CPU, where PyTorch's fused kernel runs at a fraction of its matmuls' rate
    (torch 2.13, AVX-512 BF16, 2 threads: 70.7 ms against 27.9 ms for 32 motions x 4 heads x 302 tokens;
    docs/bench/mdm_attention_session38_cpu.json); the probabilities are rounded to q's dtype before the second matmul.
    """
    scale = q.shape[-1] ** -0.5
    if attend is not None and bool(attend.all()):  # no padded key (one length for the batch): skip the fill
        attend = None
    out = []
    for b in range(0, q.shape[0], chunk):
        s = torch.matmul(q[b : b + chunk] * scale, k[b : b + chunk].transpose(-1, -2))
        if attend is not None:
            s = s.masked_fill(~attend[b : b + chunk], float("-inf"))
        out.append(torch.matmul(torch.softmax(s, -1, dtype=torch.float32).to(q.dtype), v[b : b + chunk]))
    return torch.cat(out)


class SelfAttention(nn.Module):
    """Multi-head self-attention softmax(Q K^T / sqrt(d_h)) V (Vaswani et al. Eq. 1) on
    ``F.scaled_dot_product_attention`` (flash / memory-efficient kernels on CUDA).

    Parameters named as in ``nn.MultiheadAttention`` (``in_proj_weight`` (3 d, d) = [W_q; W_k; W_v],
    ``in_proj_bias`` (3 d,), ``out_proj``), so its state dict loads unchanged.
    """

    def __init__(self, d_model: int, num_heads: int, dropout: float):
        super().__init__()
        self.num_heads, self.dropout = num_heads, dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d_model, d_model))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * d_model))
        self.out_proj = nn.Linear(d_model, d_model)
        nn.init.xavier_uniform_(self.in_proj_weight)  # the initialisation of nn.MultiheadAttention
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, x: torch.Tensor, attend: torch.Tensor | None) -> torch.Tensor:
        """x: (B, L, d); attend: (B, 1, 1, L) bool, True on keys that may be attended (None: all)."""
        B, L, D = x.shape
        qkv = F.linear(x, self.in_proj_weight, self.in_proj_bias).view(B, L, 3, self.num_heads, D // self.num_heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, heads, L, d_h)
        if (
            CPU_BF16_BLOCKED_ATTENTION
            and q.device.type == "cpu"
            and q.dtype == torch.bfloat16
            and not torch.is_grad_enabled()
        ):
            o = blocked_attention(q, k, v, attend)  # sampling under generate --bf16 (no dropout out of training)
        else:
            p = self.dropout if self.training else 0.0  # dropout on the attention weights, as nn.MultiheadAttention
            o = F.scaled_dot_product_attention(q, k, v, attn_mask=attend, dropout_p=p)
        return self.out_proj(o.transpose(1, 2).reshape(B, L, D))


class EncoderLayer(nn.Module):
    """Pre-LN transformer layer (``nn.TransformerEncoderLayer(norm_first=True, activation='gelu')``):
    h = x + Drop(Attn(LN_1(x))), out = h + Drop(W_2 Drop(GELU(W_1 LN_2(h))))."""

    def __init__(self, d_model: int, num_heads: int, ff_dim: int, dropout: float):
        super().__init__()
        self.self_attn = SelfAttention(d_model, num_heads, dropout)
        self.linear1 = nn.Linear(d_model, ff_dim)
        self.linear2 = nn.Linear(ff_dim, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, attend: torch.Tensor | None) -> torch.Tensor:
        x = x + self.dropout1(self.self_attn(self.norm1(x), attend))
        return x + self.dropout2(self.linear2(self.dropout(F.gelu(self.linear1(self.norm2(x))))))


class Encoder(nn.Module):
    """A stack of :class:`EncoderLayer` and a final LayerNorm, called like ``nn.TransformerEncoder``
    (``src_key_padding_mask`` (B, L) bool, True on padded keys) with the same state-dict keys."""

    def __init__(self, d_model: int, num_heads: int, ff_dim: int, dropout: float, num_layers: int):
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(d_model, num_heads, ff_dim, dropout) for _ in range(num_layers))
        self.norm = nn.LayerNorm(d_model)

    def forward(self, x: torch.Tensor, src_key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
        # Key padding: padded keys get probability 0 in every softmax; padded queries still attend to the
        # step and text tokens (never padded), so no row is empty, and their outputs are discarded later.
        attend = None if src_key_padding_mask is None else src_key_padding_mask.logical_not()[:, None, None, :]
        for layer in self.layers:
            x = layer(x, attend)
        return self.norm(x)


class MDM(nn.Module):
    """Text-conditioned x_0-predicting transformer denoiser (see the module docstring)."""

    def __init__(self, config: MDMConfig | None = None):
        super().__init__()
        self.config = c = config or MDMConfig()
        if c.d_model % c.num_heads:
            raise InputError(f"MDM config: d_model {c.d_model} is not divisible by num_heads {c.num_heads}")
        self.normalizer = Normalizer(c.feature_dim)
        self.input_proj = nn.Linear(c.feature_dim, c.d_model)
        self.text_proj = nn.Linear(c.text_dim, c.d_model)
        self.null_text = nn.Parameter(torch.zeros(c.d_model))
        self.time_mlp = nn.Sequential(nn.Linear(c.d_model, c.d_model), nn.SiLU(), nn.Linear(c.d_model, c.d_model))
        self.register_buffer(
            "pos_enc", sinusoidal_embedding(torch.arange(c.max_frames + 2), c.d_model), persistent=False
        )
        self.pos_drop = nn.Dropout(c.dropout)
        self.encoder = Encoder(c.d_model, c.num_heads, c.ff_dim, c.dropout, c.num_layers)
        self.output_proj = nn.Linear(c.d_model, c.feature_dim)

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        text_emb: torch.Tensor,
        mask: torch.Tensor,
        keep_cond: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Predict normalised x_0.

        x_t: (B, n, 47) normalised noisy motion; t: (B,) integer diffusion steps; text_emb: (B, 384);
        mask: (B, n) bool, True on valid frames; keep_cond: (B,) bool, False replaces the text token
        by the learned null token (default: keep all). Returns (B, n, 47), zero on padded frames.
        """
        B, n, _ = x_t.shape
        if n > self.config.max_frames:
            raise InputError(f"motion has {n} frames, the model supports at most {self.config.max_frames}")
        t = torch.as_tensor(t, device=x_t.device).reshape(-1).expand(B)
        step_tok = self.time_mlp(sinusoidal_embedding(t, self.config.d_model))
        text_tok = self.text_proj(text_emb)
        if keep_cond is not None:
            text_tok = torch.where(keep_cond[:, None], text_tok, self.null_text.expand_as(text_tok))
        tokens = torch.cat([step_tok[:, None], text_tok[:, None], self.input_proj(x_t)], dim=1)
        tokens = self.pos_drop(tokens + self.pos_enc[: n + 2])
        pad = torch.cat([mask.new_ones(B, 2), mask], dim=1).logical_not()
        h = self.encoder(tokens, src_key_padding_mask=pad)
        return self.output_proj(h[:, 2:]) * mask[..., None]

    def predict_x0(
        self, x_t: torch.Tensor, t: torch.Tensor, text_emb: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """Conditional single-step prediction p(M_d, d, c) (normalised), differentiable."""
        return self(x_t, t, text_emb, mask)

    def guided_x0(
        self, x_t: torch.Tensor, t: torch.Tensor, text_emb: torch.Tensor, mask: torch.Tensor, guidance: float
    ) -> torch.Tensor:
        """Classifier-free guidance x0 = x0_u + s (x0_c - x0_u), both passes in one batched forward."""
        if guidance == 1.0:
            return self(x_t, t, text_emb, mask).to(x_t.dtype)
        B = x_t.shape[0]
        t = torch.as_tensor(t, device=x_t.device).reshape(-1).expand(B)
        keep = torch.cat([torch.ones(B, dtype=torch.bool), torch.zeros(B, dtype=torch.bool)]).to(x_t.device)
        out = self(
            torch.cat([x_t, x_t]), torch.cat([t, t]), torch.cat([text_emb, text_emb]), torch.cat([mask, mask]), keep
        ).to(x_t.dtype)  # under autocast the passes may be bfloat16; the combination stays in x_t's precision
        x0_c, x0_u = out[:B], out[B:]
        return x0_u + guidance * (x0_c - x0_u)


class SwitchedMDM(MDM):
    """Two denoisers along one reverse chain: this model's own weights at the noisy steps t >= ``switch_step`` and
    ``refiner``'s at the clean steps t < ``switch_step`` (``robotmdm compose-models``, learn/diffusion/blend.py).

    What a motion shows is settled at high noise, its physical detail at low noise (the premise of
    ``finetune --critic-max-step-fraction``): with MDM as the base and its RobotMDM fine-tune as the refiner, the
    chain keeps MDM's content and takes the fine-tune's physical corrections. Both must share the feature
    normaliser (a fine-tune keeps its base's); each sample of a batch is routed by its own t, so training-style
    batches of mixed steps work too. Sampling, guidance and every consumer of :class:`MDM` see one model.

    ``columns`` splits the prediction by feature column as well (robot/motion.py :func:`feature_columns`): where the
    refiner denoises, x0 = m * x0_refiner + (1 - m) * x0_base with m the group's (47,) mask, both models at the same
    x_t. With 'lower' and switch_step = T the fine-tune sets the root and the legs along the whole chain and the base
    the arms and neck (issue #16: the FID every fine-tune adds sits in the arm families, its tracking gain in the
    legs); 'all' (default) is the plain step split.
    """

    def __init__(self, config: MDMConfig, refiner: MDM, switch_step: int, columns: str = "all"):
        super().__init__(config)
        if refiner.config != config:
            raise InputError("SwitchedMDM: the refiner's model config differs from the base's")
        if switch_step < 0:
            raise InputError(f"SwitchedMDM: switch_step must be >= 0, got {switch_step}")
        self.refiner = refiner
        self.switch_step = int(switch_step)
        self.columns = columns
        self.refiner_columns = None if columns == "all" else torch.from_numpy(feature_columns(columns))
        """(47,) bool: the columns the refiner's prediction sets where it denoises (None: every column)."""

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        text_emb: torch.Tensor,
        mask: torch.Tensor,
        keep_cond: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """As :meth:`MDM.forward`; sample b is denoised by the refiner where t_b < switch_step (on its columns only
        when ``columns`` is not 'all')."""
        B = x_t.shape[0]
        t = torch.as_tensor(t, device=x_t.device).reshape(-1).expand(B)
        low = t < self.switch_step
        refine = self.refiner if self.refiner_columns is None else self._refine_columns
        if not bool(low.any()):
            return super().forward(x_t, t, text_emb, mask, keep_cond)
        if bool(low.all()):
            return refine(x_t, t, text_emb, mask, keep_cond)
        out = torch.empty_like(x_t)  # a mixed batch: each model on its own rows only
        for rows, net in ((low, refine), (~low, super().forward)):
            kc = keep_cond[rows] if keep_cond is not None else None
            out[rows] = net(x_t[rows], t[rows], text_emb[rows], mask[rows], kc)
        return out

    def _refine_columns(
        self, x_t: torch.Tensor, t: torch.Tensor, text_emb: torch.Tensor, mask: torch.Tensor, keep_cond
    ) -> torch.Tensor:
        assert self.refiner_columns is not None
        base = super().forward(x_t, t, text_emb, mask, keep_cond)
        ref = self.refiner(x_t, t, text_emb, mask, keep_cond)
        return torch.where(self.refiner_columns.to(x_t.device), ref, base)
