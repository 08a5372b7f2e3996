"""Local Cross-modal Attention (LCA), DGCAN's fusion block, and its sine positional encoding.

Every RGB feature (the *query*) attends to the depth features (*keys* and *values*) in the
``k × k`` window around its own position; the attended depth feature is projected, concatenated to
the RGB feature and fused back to ``C`` channels by a bias-free 1×1 convolution:
``F = f(X_R ‖ r(X_R, X_D))`` (paper, eq. 7).

Implementation (exact and differentiable; no approximate or shifted-window kernel such as natten):

1. The depth map ``X_D`` is zero-padded by ``p = k // 2``; ``V = conv_v(pad(X_D))`` — taken before
   any positional encoding, so padded positions of ``V`` hold the convolution's bias (as in the
   official code).
2. A DETR-style sine positional encoding (``normalize=True``, scale 2π, temperature 10⁴, computed
   with a mask that marks the padding) is added to the query and to the padded key. Inside the
   image the key's encoding equals the query's at the same position.
3. ``Q = conv_q(X_R + PE) / sqrt(head_dim)``, ``K = conv_k(pad(X_D) + PE)``; ``K`` and ``V`` are
   unfolded to ``(B, C, H, W, k²)`` (or, equivalently and lighter, visited one window offset at a
   time as shifted views of the padded maps, see ``implementation``).
4. Attention logits, one of two modes:

   - ``"head"`` (the paper, default): ``C`` channels split into ``heads`` groups of
     ``head_dim = C / heads``; a logit is the dot product ``q·k`` over a head's channels, so every
     head has one softmax over the ``k²`` window (multi-head attention as in Vaswani et al. and
     SASA).
   - ``"channel"`` (the official code): the element-wise product ``q ⊙ k`` with no sum, so every
     channel has its own softmax over the window and the "heads" are only a reshape.

5. ``out = conv_out(Σ_window softmax · V)``; ``fused = conv_fuse([X_R ‖ out])`` (2C → C, no bias).
   The official code concatenates the query *with* its positional encoding, ``X_R + PE``; that is
   ``fuse_with_encoding=True`` (off by default, following the paper's equation).

There is no residual connection and no normalisation (as in the code). Convolutions are initialised
with Kaiming-normal (fan-out), biases zero.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from graspnet_planar.errors import ConfigError

__all__ = ["ATTENTION_LOGITS", "LocalCrossAttention", "sine_positional_encoding"]

#: The two attention-logit modes: per head (the paper) or per channel (the official code).
ATTENTION_LOGITS = ("head", "channel")


def sine_positional_encoding(
    valid: torch.Tensor,
    channels: int,
    *,
    temperature: float = 10000.0,
    scale: float = 2 * math.pi,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """DETR-style 2-D sine positional encoding of a grid with a validity mask.

    The first ``channels / 2`` channels encode the row (interleaved sin, cos of the normalised
    cumulative count of valid cells down each column), the second half the column.

    Parameters
    ----------
    valid : (H, W) bool tensor
        True where the grid holds real data (False on padding).
    channels : int
        Number of encoding channels, even.
    temperature : float
        Base of the frequency ladder.
    scale : float
        The normalised coordinates run over ``(0, scale]``.
    dtype : torch dtype
        Floating type of the computation and the result.

    Returns
    -------
    (channels, H, W) tensor
    """
    if channels % 2:
        raise ConfigError(f"the sine positional encoding needs an even channel count, got {channels}")
    num_feats = channels // 2
    m = valid.to(dtype)
    y = m.cumsum(0)
    x = m.cumsum(1)
    eps = 1e-6
    y = y / (y[-1:, :] + eps) * scale
    x = x / (x[:, -1:] + eps) * scale
    i = torch.arange(num_feats, dtype=dtype, device=valid.device)
    dim_t = temperature ** (2 * torch.div(i, 2, rounding_mode="floor") / num_feats)
    px = x[..., None] / dim_t
    py = y[..., None] / dim_t
    h, w = valid.shape
    px = torch.stack([px[..., 0::2].sin(), px[..., 1::2].cos()], dim=-1).reshape(h, w, -1)
    py = torch.stack([py[..., 0::2].sin(), py[..., 1::2].cos()], dim=-1).reshape(h, w, -1)
    return torch.cat([py, px], dim=-1).permute(2, 0, 1).contiguous()


def _conv1x1(cin: int, cout: int, bias: bool = True) -> nn.Conv2d:
    conv = nn.Conv2d(cin, cout, 1, bias=bias)
    nn.init.kaiming_normal_(conv.weight, mode="fan_out", nonlinearity="relu")
    if conv.bias is not None:
        nn.init.zeros_(conv.bias)
    return conv


class LocalCrossAttention(nn.Module):
    """LCA: RGB queries attend to depth keys/values in a ``window × window`` neighbourhood.

    Parameters
    ----------
    channels : int
        ``C`` of both feature maps (the paper's ``C' = C``).
    window : int
        Odd window size ``k`` (DGCAN: 5 after res2, 3 after res3 and res4).
    heads : int
        Number of heads (DGCAN: 8); must divide ``channels``.
    logits : {"head", "channel"}
        Attention-logit mode (see the module docstring). Default: the paper's per-head logits.
    positional_encoding : bool
        Add the sine positional encoding to queries and keys (DGCAN: yes).
    fuse_with_encoding : bool
        Concatenate ``X_R + PE`` (the official code) instead of ``X_R`` (the paper) before the fuse
        convolution.
    implementation : {"auto", "unfold", "shift"}
        How the windows are formed (the results are equal): ``unfold`` materialises the unfolded
        keys and values; ``shift`` loops over the k² offsets with shifted views (no unfolded
        copies); ``auto`` takes ``shift`` for per-head logits (≈3× faster forward on CPU) and
        ``unfold`` for per-channel ones (where the shifted form is slower).
    """

    def __init__(
        self,
        channels: int,
        window: int,
        *,
        heads: int = 8,
        logits: Literal["head", "channel"] = "head",
        positional_encoding: bool = True,
        fuse_with_encoding: bool = False,
        implementation: Literal["auto", "unfold", "shift"] = "auto",
    ) -> None:
        super().__init__()
        if implementation not in ("auto", "unfold", "shift"):
            raise ConfigError(f"LCA implementation must be auto, unfold or shift, got {implementation!r}")
        self.implementation = implementation
        if window < 1 or window % 2 == 0:
            raise ConfigError(f"the LCA window must be a positive odd size, got {window}")
        if heads < 1 or channels % heads:
            raise ConfigError(f"the LCA head count {heads} must divide the channel count {channels}")
        if logits not in ATTENTION_LOGITS:
            raise ConfigError(f"attention logits must be one of {', '.join(ATTENTION_LOGITS)}, got {logits!r}")
        if positional_encoding and channels % 2:
            raise ConfigError(f"the positional encoding needs an even channel count, got {channels}")
        self.channels, self.window, self.heads, self.logits = channels, window, heads, logits
        self.head_dim = channels // heads
        self.positional_encoding = positional_encoding
        self.fuse_with_encoding = fuse_with_encoding
        self.query = _conv1x1(channels, channels)
        self.key = _conv1x1(channels, channels)
        self.value = _conv1x1(channels, channels)
        self.out = _conv1x1(channels, channels)
        self.fuse = _conv1x1(2 * channels, channels, bias=False)

    def extra_repr(self) -> str:
        return f"channels={self.channels}, window={self.window}, heads={self.heads}, logits={self.logits!r}"

    def encoding(
        self, height: int, width: int, device: torch.device, dtype: torch.dtype = torch.float32
    ) -> torch.Tensor:
        """(C, H + 2p, W + 2p) positional encoding of the padded key grid (its centre is the query's)."""
        p = self.window // 2
        valid = torch.zeros(height + 2 * p, width + 2 * p, dtype=torch.bool, device=device)
        valid[p : p + height, p : p + width] = True
        return sine_positional_encoding(valid, self.channels, dtype=dtype)

    def attend(self, query: torch.Tensor, key: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The refined depth feature and the (possibly encoded) query.

        Parameters
        ----------
        query : (B, C, H, W) tensor
            RGB features.
        key : (B, C, H, W) tensor
            Depth features.

        Returns
        -------
        refined : (B, C, H, W) tensor
            ``conv_out`` of the attended depth values.
        query_in : (B, C, H, W) tensor
            The query with its positional encoding (the query itself without one).
        """
        if query.shape != key.shape or query.ndim != 4 or query.shape[1] != self.channels:
            raise ConfigError(
                f"LCA expects two (B, {self.channels}, H, W) maps of one shape, got {tuple(query.shape)} "
                f"and {tuple(key.shape)}"
            )
        h, w = query.shape[-2:]
        p = self.window // 2
        padded = F.pad(key, (p, p, p, p))
        value = self.value(padded)
        if self.positional_encoding:
            pe = self.encoding(h, w, query.device, torch.float64 if query.dtype == torch.float64 else torch.float32)
            pe = pe.to(query.dtype)
            query_in = query + pe[:, p : p + h, p : p + w]
            key_in = padded + pe
        else:
            query_in, key_in = query, padded
        q = self.query(query_in) * (self.head_dim**-0.5)
        kk = self.key(key_in)
        if self.implementation == "shift" or (self.implementation == "auto" and self.logits == "head"):
            refined = self._windows_shift(q, kk, value)
        else:
            refined = self._windows_unfold(q, kk, value)
        return self.out(refined), query_in

    def _windows_unfold(self, q: torch.Tensor, kk: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """Windowed attention with keys and values unfolded to (B, C, H, W, k²)."""
        b, c, h, w = q.shape
        k = self.window
        keys = kk.unfold(2, k, 1).unfold(3, k, 1).reshape(b, c, h, w, k * k)
        values = value.unfold(2, k, 1).unfold(3, k, 1).reshape(b, c, h, w, k * k)
        if self.logits == "channel":
            attn = torch.softmax(q.unsqueeze(-1) * keys, dim=-1)
            return (attn * values).sum(-1)
        nh, hd = self.heads, self.head_dim
        logits = (q.reshape(b, nh, hd, h, w, 1) * keys.reshape(b, nh, hd, h, w, k * k)).sum(2)
        attn = torch.softmax(logits, dim=-1)
        return (attn.unsqueeze(2) * values.reshape(b, nh, hd, h, w, k * k)).sum(-1).reshape(b, c, h, w)

    def _windows_shift(self, q: torch.Tensor, kk: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """The same attention, one window offset at a time over shifted views of the padded maps.

        Never materialises the (B, C, H, W, k²) unfolded keys and values: with per-head logits only
        the (B, heads, H, W, k²) logits are stacked, which makes it faster and lighter.
        """
        b, c, h, w = q.shape
        k = self.window
        nh, hd = (self.heads, self.head_dim) if self.logits == "head" else (c, 1)
        qh = q.reshape(b, nh, hd, h, w)
        offsets = [(i, j) for i in range(k) for j in range(k)]
        logits = torch.stack(
            [(qh * kk[:, :, i : i + h, j : j + w].reshape(b, nh, hd, h, w)).sum(2) for i, j in offsets], dim=-1
        )
        attn = torch.softmax(logits, dim=-1)
        refined = torch.zeros_like(qh)
        for n, (i, j) in enumerate(offsets):
            refined = refined + attn[..., n].unsqueeze(2) * value[:, :, i : i + h, j : j + w].reshape(b, nh, hd, h, w)
        return refined.reshape(b, c, h, w)

    def forward(self, query: torch.Tensor, key: torch.Tensor) -> torch.Tensor:
        """Fused features ``(B, C, H, W)`` of RGB ``query`` and depth ``key`` maps of one shape."""
        refined, query_in = self.attend(query, key)
        return self.fuse(torch.cat([query_in if self.fuse_with_encoding else query, refined], dim=1))
