"""The Nature DQN network (Mnih et al. 2015), with an optional dueling head.

Input: uint8 observations ``(..., 4, 84, 84)`` as the env stacks them (frames first); they are
moved to channels-last and scaled to [0, 1] inside the network, so the replay buffer keeps uint8.

The convolutions are written as patch extraction times a matrix. Inside a ``lax.scan`` XLA's CPU
backend lowers the weight gradient of ``lax.conv`` to a convolution with non-canonical dimension
labels that it runs through its slow generic emitter (an update took ~0.9 s instead of ~45 ms);
slices and matrix products stay on the fast path, and the result is the same convolution
(``tests/test_train.py`` checks it against ``flax.linen.Conv``).
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp


class PatchConv(nn.Module):
    """A VALID-padded strided 2-D convolution, NHWC, kernel (k, k, in, out) like ``nn.Conv``.

    With the stride dividing the kernel and the input (all three Nature layers), the input is first
    folded space-to-depth by the stride, which turns the convolution into a stride-1 one with
    (k/s)^2 taps: few, contiguous slices instead of k^2 strided ones (each of which XLA copies).
    """

    features: int
    kernel_size: int
    stride: int

    @nn.compact
    def __call__(self, x):
        *lead, h, w, c = x.shape
        k, s = self.kernel_size, self.stride
        if k % s or h % s or w % s:
            raise ValueError(f"PatchConv needs the stride {s} to divide the kernel {k} and the input {h}x{w}")
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (k, k, c, self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        t, hs, ws = k // s, h // s, w // s
        oh, ow = hs - t + 1, ws - t + 1
        # Space-to-depth: (..., hs, s, ws, s, c) -> (..., hs, ws, s, s, c).
        x = x.reshape(*lead, hs, s, ws, s, c)
        x = jnp.moveaxis(x, -4, -3).reshape(*lead, hs, ws, s * s * c)
        taps = [x[..., a : a + oh, b : b + ow, :] for a in range(t) for b in range(t)]
        patches = jnp.concatenate(taps, axis=-1)  # features ordered (a, b, dy, dx, c)
        # Kernel row kh = a*s + dy, column kw = b*s + dx, reordered to the same feature order.
        folded = kernel.reshape(t, s, t, s, c, self.features).transpose(0, 2, 1, 3, 4, 5)
        return patches @ folded.reshape(k * k * c, self.features) + bias


class NatureQNetwork(nn.Module):
    num_actions: int
    dueling: bool = False
    # The convolution module, constructed as conv(features, kernel_size, stride): benchmarks swap
    # in other formulations of the same layer to time them inside the same network.
    conv: type = PatchConv

    @nn.compact
    def __call__(self, obs):
        x = jnp.moveaxis(obs, -3, -1).astype(jnp.float32) / 255.0
        x = nn.relu(self.conv(32, 8, 4)(x))
        x = nn.relu(self.conv(64, 4, 2)(x))
        x = nn.relu(self.conv(64, 3, 1)(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        if not self.dueling:
            x = nn.relu(nn.Dense(512)(x))
            return nn.Dense(self.num_actions)(x)
        value = nn.Dense(1)(nn.relu(nn.Dense(512)(x)))
        advantage = nn.Dense(self.num_actions)(nn.relu(nn.Dense(512)(x)))
        return value + advantage - advantage.mean(axis=-1, keepdims=True)
