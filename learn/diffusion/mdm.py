"""The MDM denoiser p(M_d, d, c) (Tevet et al. 2023; RobotMDM Sec. 3): a transformer encoder that
predicts the clean motion M_0 from a noised motion M_d, the diffusion step d and a text embedding c.

Sequence (batch, 2 + n, d_model): [step token, text token, frame_1 .. frame_n]
- frame tokens: Linear(47 -> d_model) of the normalised noisy features;
- step token: sinusoidal embedding of d, then MLP (d_model -> d_model -> d_model, SiLU);
- text token: Linear(384 -> d_model) of the frozen sentence embedding, or a learned "no condition"
  token where the condition is dropped (classifier-free guidance, Ho & Salimans 2022);
- sinusoidal positional encoding added to every token; a key-padding mask hides padded frames;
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
from torch import nn

from robotmdm.learn.diffusion.text_encoder import EMBED_DIM
from robotmdm.learn.normalization import feature_std_floor, live_columns
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, MOTION_FPS


@dataclass
class MDMConfig:
    """Shape of the MDM denoiser."""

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
        layer = nn.TransformerEncoderLayer(
            c.d_model, c.num_heads, c.ff_dim, c.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(
            layer, c.num_layers, norm=nn.LayerNorm(c.d_model), enable_nested_tensor=False
        )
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
            return self(x_t, t, text_emb, mask)
        B = x_t.shape[0]
        t = torch.as_tensor(t, device=x_t.device).reshape(-1).expand(B)
        keep = torch.cat([torch.ones(B, dtype=torch.bool), torch.zeros(B, dtype=torch.bool)]).to(x_t.device)
        out = self(
            torch.cat([x_t, x_t]), torch.cat([t, t]), torch.cat([text_emb, text_emb]), torch.cat([mask, mask]), keep
        )
        x0_c, x0_u = out[:B], out[B:]
        return x0_u + guidance * (x0_c - x0_u)
