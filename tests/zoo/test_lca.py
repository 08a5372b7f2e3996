"""Local Cross-modal Attention against a slow per-pixel reference, both logit modes."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from graspnet_planar.errors import ConfigError  # noqa: E402
from model_zoo.dgcan.lca import LocalCrossAttention, sine_positional_encoding  # noqa: E402


def slow_encoding(valid, channels, temperature=10000.0):
    """DETR's sine encoding, one cell at a time."""
    h, w = valid.shape
    f = channels // 2
    out = torch.zeros(channels, h, w, dtype=torch.float64)
    for r in range(h):
        for c in range(w):
            y = valid[: r + 1, c].sum().item() / (valid[:, c].sum().item() + 1e-6) * 2 * math.pi
            x = valid[r, : c + 1].sum().item() / (valid[r, :].sum().item() + 1e-6) * 2 * math.pi
            for k in range(f):
                dim = temperature ** (2 * (k // 2) / f)
                trig = math.sin if k % 2 == 0 else math.cos
                out[k, r, c] = trig(y / dim)
                out[f + k, r, c] = trig(x / dim)
    return out


def conv(layer, x):
    """A 1×1 convolution applied to one feature vector."""
    y = layer.weight[:, :, 0, 0] @ x
    return y + layer.bias if layer.bias is not None else y


def slow_lca(module, query, key):
    """The LCA output computed pixel by pixel from the module's weights."""
    _, c, h, w = query.shape
    k, p = module.window, module.window // 2
    valid = torch.zeros(h + 2 * p, w + 2 * p, dtype=torch.bool)
    valid[p : p + h, p : p + w] = True
    pe = slow_encoding(valid, c) if module.positional_encoding else torch.zeros(c, h + 2 * p, w + 2 * p)
    out = torch.zeros(1, c, h, w, dtype=torch.float64)
    heads, hd = module.heads, c // module.heads
    for i in range(h):
        for j in range(w):
            q_in = query[0, :, i, j] + pe[:, i + p, j + p]
            q = conv(module.query, q_in) / math.sqrt(hd)
            keys, values = [], []
            for di in range(-p, p + 1):
                for dj in range(-p, p + 1):
                    m, n = i + di, j + dj
                    inside = 0 <= m < h and 0 <= n < w
                    feat = key[0, :, m, n] if inside else torch.zeros(c, dtype=torch.float64)
                    keys.append(conv(module.key, feat + pe[:, m + p, n + p]))
                    values.append(conv(module.value, feat))
            keys_t, values_t = torch.stack(keys, 1), torch.stack(values, 1)  # (C, k²)
            refined = torch.zeros(c, dtype=torch.float64)
            if module.logits == "channel":
                for ch in range(c):
                    a = torch.softmax(q[ch] * keys_t[ch], dim=0)
                    refined[ch] = (a * values_t[ch]).sum()
            else:
                for head in range(heads):
                    sl = slice(head * hd, (head + 1) * hd)
                    a = torch.softmax((q[sl, None] * keys_t[sl]).sum(0), dim=0)
                    refined[sl] = (values_t[sl] * a[None]).sum(1)
            attended = conv(module.out, refined)
            first = q_in if module.fuse_with_encoding else query[0, :, i, j]
            out[0, :, i, j] = conv(module.fuse, torch.cat([first, attended]))
    assert k * k == len(keys)
    return out


@pytest.mark.parametrize(
    ("logits", "window", "fuse_with_encoding", "positional_encoding", "implementation"),
    [
        ("head", 3, False, True, "auto"),
        ("channel", 3, False, True, "auto"),
        ("head", 5, True, True, "unfold"),
        ("channel", 5, False, False, "shift"),
        ("head", 3, False, False, "unfold"),
        ("channel", 3, True, True, "shift"),
    ],
)
def test_lca_equals_the_per_pixel_reference(logits, window, fuse_with_encoding, positional_encoding, implementation):
    torch.manual_seed(0)
    module = LocalCrossAttention(
        8,
        window,
        heads=2,
        logits=logits,
        fuse_with_encoding=fuse_with_encoding,
        positional_encoding=positional_encoding,
        implementation=implementation,
    ).double()
    for param in module.parameters():  # non-zero biases, so the padded values (= the bias) matter
        torch.nn.init.normal_(param, std=0.5)
    query = torch.randn(1, 8, 4, 5, dtype=torch.float64)
    key = torch.randn(1, 8, 4, 5, dtype=torch.float64)
    with torch.no_grad():
        fast = module(query, key)
        slow = slow_lca(module, query, key)
    torch.testing.assert_close(fast, slow, atol=1e-9, rtol=1e-9)


def test_the_two_logit_modes_differ():
    torch.manual_seed(1)
    a = LocalCrossAttention(8, 3, heads=2, logits="head")
    b = LocalCrossAttention(8, 3, heads=2, logits="channel")
    b.load_state_dict(a.state_dict())
    x, y = torch.randn(1, 8, 5, 5), torch.randn(1, 8, 5, 5)
    assert not torch.allclose(a(x, y), b(x, y), atol=1e-4)


def test_encoding_matches_the_slow_one_and_the_key_centre_equals_the_query():
    valid = torch.zeros(7, 8, dtype=torch.bool)
    valid[1:6, 1:7] = True
    torch.testing.assert_close(sine_positional_encoding(valid, 8).double(), slow_encoding(valid, 8), atol=1e-5, rtol=0)
    full = sine_positional_encoding(torch.ones(5, 6, dtype=torch.bool), 8)
    torch.testing.assert_close(sine_positional_encoding(valid, 8)[:, 1:6, 1:7], full)


def test_gradients_reach_both_inputs_and_batches_are_independent():
    torch.manual_seed(2)
    module = LocalCrossAttention(16, 5, heads=8)
    q = torch.randn(2, 16, 6, 7, requires_grad=True)
    k = torch.randn(2, 16, 6, 7, requires_grad=True)
    out = module(q, k)
    assert out.shape == (2, 16, 6, 7)
    out[0].sum().backward()
    assert q.grad.abs()[0].sum() > 0 and k.grad.abs()[0].sum() > 0
    assert q.grad[1].abs().max() == 0 and k.grad[1].abs().max() == 0


def test_bad_settings_are_config_errors():
    with pytest.raises(ConfigError, match="odd"):
        LocalCrossAttention(8, 4)
    with pytest.raises(ConfigError, match="divide"):
        LocalCrossAttention(12, 3, heads=8)
    with pytest.raises(ConfigError, match="head, channel"):
        LocalCrossAttention(8, 3, logits="dot")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="implementation"):
        LocalCrossAttention(8, 3, implementation="natten")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="shape"):
        LocalCrossAttention(8, 3)(torch.zeros(1, 8, 4, 4), torch.zeros(1, 8, 4, 5))
