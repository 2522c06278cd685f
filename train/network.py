"""The Nature DQN network (Mnih et al. 2015), with an optional dueling head.

Input: uint8 observations ``(..., 4, 84, 84)`` as the env stacks them (frames first); they are
moved to channels-last and scaled to [0, 1] inside the network, so the replay buffer keeps uint8.

The convolutions are written as matrix products, the same convolution as ``flax.linen.Conv``
(``tests/test_train.py`` checks outputs and gradients against it), because XLA:CPU runs them
faster that way:

* inside a ``lax.scan``, autodiff's weight gradient of ``lax.conv`` is a convolution with
  non-canonical dimension labels that XLA:CPU leaves to its slow generic emitter (an update took
  ~0.9 s instead of ~45 ms);
* layer 1, with its 4 input channels, is a poor fit for XLA's convolution kernels (9 ms forward
  and 18-20 ms for its weight gradient at batch 32, against 3 ms and 7.6 ms as products here).

Each layer is folded space-to-depth by its stride (the stride divides the kernel and the input in
all three Nature layers), which leaves a stride-1 convolution with (k/s)^2 taps. ``ShiftConv``
multiplies every input position by every tap's weights in one product and adds the taps' outputs
at their offsets; ``PatchConv`` gathers the taps into patches first and multiplies once.
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp


def space_to_depth(x, s: int):
    """(..., h, w, c) -> (..., h/s, w/s, s*s*c), features ordered (dy, dx, c)."""
    if s == 1:
        return x
    *lead, h, w, c = x.shape
    x = x.reshape(*lead, h // s, s, w // s, s, c)
    return jnp.moveaxis(x, -4, -3).reshape(*lead, h // s, w // s, s * s * c)


def _check_folds(k: int, s: int, h: int, w: int, name: str):
    if k % s or h % s or w % s:
        raise ValueError(f"{name} needs the stride {s} to divide the kernel {k} and the input {h}x{w}")


def fold_taps(kernel, s: int):
    """A (k, k, c, f) kernel as the (s*s*c, t*t*f) matrix of its t = k/s taps on the space-to-depth
    input: row (dy, dx, c), column (a, b, f) holds kernel[a*s + dy, b*s + dx, c, f]."""
    k, _, c, f = kernel.shape
    t = k // s
    return kernel.reshape(t, s, t, s, c, f).transpose(1, 3, 4, 0, 2, 5).reshape(s * s * c, t * t * f)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def shift_conv(x, taps, t: int):
    """A VALID stride-1 convolution of ``x`` (..., H, W, C) with ``t`` x ``t`` taps given as one
    (C, t*t*F) matrix (``fold_taps``): ``y = x @ taps`` at every position, then output (i, j) sums
    tap (a, b) of position (i + a, j + b)."""
    *lead, hs, ws, _ = x.shape
    f = taps.shape[1] // (t * t)
    oh, ow = hs - t + 1, ws - t + 1
    y = (x @ taps).reshape(*lead, hs, ws, t, t, f)
    return sum(y[..., a : a + oh, b : b + ow, a, b, :] for a in range(t) for b in range(t))


def _shift_conv_fwd(x, taps, t):
    return shift_conv(x, taps, t), (x, taps)


def _shift_conv_bwd(t, residuals, g):
    # The gradient with respect to y is g placed at each tap's offset: one padded copy of g per tap.
    # Written by hand because autodiff's version of it transposes that (..., H, W, t*t*F) array before
    # the weight product, a copy that took longer than the product itself.
    x, taps = residuals
    *lead, hs, ws, c = x.shape
    none = [(0, 0)] * len(lead)
    dy = jnp.concatenate([jnp.pad(g, none + [(a, t - 1 - a), (b, t - 1 - b), (0, 0)])
                          for a in range(t) for b in range(t)], axis=-1)
    m = x.size // c
    dtaps = x.reshape(m, c).T @ dy.reshape(m, -1)
    dx = dy @ taps.T  # dropped by XLA where x needs no gradient (the network's input)
    return dx, dtaps


shift_conv.defvjp(_shift_conv_fwd, _shift_conv_bwd)


def _kernel_and_bias(module: nn.Module, k: int, c: int, features: int):
    """The (k, k, c, features) kernel and bias every convolution here declares, as ``nn.Conv`` does."""
    kernel = module.param("kernel", nn.initializers.lecun_normal(), (k, k, c, features))
    return kernel, module.param("bias", nn.initializers.zeros, (features,))


class ShiftConv(nn.Module):
    """A VALID-padded strided 2-D convolution, NHWC, kernel (k, k, in, out) like ``nn.Conv``:
    space-to-depth, then ``shift_conv``."""

    features: int
    kernel_size: int
    stride: int

    @nn.compact
    def __call__(self, x):
        *_, h, w, c = x.shape
        k, s = self.kernel_size, self.stride
        _check_folds(k, s, h, w, "ShiftConv")
        kernel, bias = _kernel_and_bias(self, k, c, self.features)
        return shift_conv(space_to_depth(x, s), fold_taps(kernel, s), k // s) + bias


def frames_to_depth(frames, s: int):
    """uint8 frames (..., c, h, w), frames first as the env stacks them, to float32 in [0, 1] folded
    space-to-depth: (..., h/s, w/s, c*s*s), features ordered (c, dy, dx) so that the innermost run
    is contiguous in the frames."""
    *lead, c, h, w = frames.shape
    n = len(lead)
    x = frames.reshape(*lead, c, h // s, s, w // s, s)
    x = x.transpose(*range(n), n + 1, n + 3, n, n + 2, n + 4)  # (..., h/s, w/s, c, dy, dx)
    return x.reshape(*lead, h // s, w // s, c * s * s).astype(jnp.float32) / 255.0


def fold_frame_taps(kernel, s: int):
    """``fold_taps`` for ``frames_to_depth``'s feature order: row (c, dy, dx)."""
    k, _, c, f = kernel.shape
    t = k // s
    return kernel.reshape(t, s, t, s, c, f).transpose(4, 1, 3, 0, 2, 5).reshape(c * s * s, t * t * f)


class FrameConv(nn.Module):
    """``ShiftConv`` of the network's input: uint8 frames (..., c, h, w) scaled to [0, 1], kernel
    (k, k, c, out) over the channels-last image as ``nn.Conv`` has it. The frames are folded
    space-to-depth straight from their stacked layout (one pass), not moved channels-last first."""

    features: int
    kernel_size: int
    stride: int

    @nn.compact
    def __call__(self, frames):
        *_, c, h, w = frames.shape
        k, s = self.kernel_size, self.stride
        _check_folds(k, s, h, w, "FrameConv")
        kernel, bias = _kernel_and_bias(self, k, c, self.features)
        return shift_conv(frames_to_depth(frames, s), fold_frame_taps(kernel, s), k // s) + bias


class PatchConv(nn.Module):
    """The same convolution as ``ShiftConv``: space-to-depth, the (k/s)^2 taps as contiguous slices
    concatenated into patches, one product (autodiff's gradient)."""

    features: int
    kernel_size: int
    stride: int

    @nn.compact
    def __call__(self, x):
        *lead, h, w, c = x.shape
        k, s = self.kernel_size, self.stride
        _check_folds(k, s, h, w, "PatchConv")
        kernel, bias = _kernel_and_bias(self, k, c, self.features)
        t = k // s
        x = space_to_depth(x, s)
        oh, ow = x.shape[-3] - t + 1, x.shape[-2] - t + 1
        patches = jnp.concatenate([x[..., a : a + oh, b : b + ow, :] for a in range(t) for b in range(t)], axis=-1)
        # Features ordered (a, b, dy, dx, c): kernel row kh = a*s + dy, column kw = b*s + dx.
        folded = kernel.reshape(t, s, t, s, c, self.features).transpose(0, 2, 1, 3, 4, 5)
        return patches @ folded.reshape(k * k * c, self.features) + bias


class NatureQNetwork(nn.Module):
    num_actions: int
    dueling: bool = False
    # The convolution modules of the three layers, each constructed as conv(features, kernel_size,
    # stride); benchmarks swap in other formulations of the same layers to time them in place. The
    # parameters keep the names PatchConv_0..2 whatever the module, so checkpoints stay loadable.
    # ``FrameConv`` as the first takes the uint8 frames themselves; any other first layer gets them
    # channels-last in [0, 1].
    convs: tuple = (FrameConv, ShiftConv, ShiftConv)

    @nn.compact
    def __call__(self, obs):
        x = obs if self.convs[0] is FrameConv else jnp.moveaxis(obs, -3, -1).astype(jnp.float32) / 255.0
        for i, (conv, (features, k, s)) in enumerate(zip(self.convs, ((32, 8, 4), (64, 4, 2), (64, 3, 1)))):
            x = nn.relu(conv(features, k, s, name=f"PatchConv_{i}")(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        if not self.dueling:
            x = nn.relu(nn.Dense(512)(x))
            return nn.Dense(self.num_actions)(x)
        value = nn.Dense(1)(nn.relu(nn.Dense(512)(x)))
        advantage = nn.Dense(self.num_actions)(nn.relu(nn.Dense(512)(x)))
        return value + advantage - advantage.mean(axis=-1, keepdims=True)
