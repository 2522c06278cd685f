"""Time per DQN update (batch 32, Nature CNN, 84x84x4 uint8, Double DQN + n-step targets, Huber,
Adam, clip 10): this project's jitted JAX update against the same update in PyTorch, on this CPU.

JAX variants (``--variants``), each ``NETWORK:MODE``:

* NETWORK ``trainer`` ``train.network.NatureQNetwork`` as the trainer builds it (ShiftConv layers:
  space-to-depth, one product with every tap's weights, the taps' outputs added at their offsets,
  a hand-written VJP);
  ``patch``   the network before ShiftConv: ``PatchConv`` layers (space-to-depth + slices + one
  product, autodiff's gradient);
  ``shift1-patch``, ``shift1-cvjp``, ``shift12-patch``, ``shift12-cvjp``, ``shift``: ShiftConv for
  layer 1 (and 2), the rest PatchConv or ``cvjp``'s convolution (``LAYER_MIXES``);
  ``linen``   the same network with ``flax.linen.Conv`` (XLA convolutions), NHWC;
  ``cvjp``    ``lax.conv`` forward with a hand-written VJP made of two canonical convolutions
  (``canonical_conv`` below: fast inside ``lax.scan`` too; checked against autodiff at start);
  ``nchw``    PatchConv whose first space-to-depth reads the (B, 4, 84, 84) frames directly
  (one transpose instead of moveaxis + reshape + moveaxis), 1/255 folded into the first kernel;
  ``bf16``    PatchConv with bfloat16 matmul operands (f32 accumulation, f32 params and Adam).
* MODE ``single``  one jitted call per update (``block_until_ready`` each);
  ``scan``    ``lax.scan`` of K updates in one jitted call (carry: params, target params,
  optimizer state; xs: K different batches), the way ``train/loop.py`` runs it;
  ``cond``    like ``scan`` plus what ``train/loop.py``'s ``maybe_update`` wraps around the update
  (``lax.cond`` on a traced flag, the hard target copy as ``jnp.where``).
  Time per update = call time / K.

PyTorch variants: ``torch`` (eager, f32, NCHW), ``torch-cl`` (channels_last), ``torch-bf16``
(CPU autocast to bfloat16), ``torch-compile`` (``torch.compile`` of the whole update, skipped if it
fails or takes longer than ``--compile-timeout``). ``torch.set_num_threads(--threads)``, default
``os.cpu_count()``.

Every variant is compiled / warmed up first (compile time reported separately: ``lower().compile()``
for JAX, first calls for torch). Then ``--rounds`` rounds, each timing every variant once for about
``--block-s`` seconds, interleaved, so that load from other processes hits all variants alike. Per
variant the median (and best) ms/update over rounds is printed, plus the median over rounds of its
ratio to ``torch`` measured in the same round (robust to drift on a shared machine). The final line
is ``ratio jax/torch: X`` = ``trainer:scan`` (the trainer's network and setting) over ``torch``.

``--xla-flags`` sets ``XLA_FLAGS`` before jax is imported. ``--sweep`` runs this script once per
setting of a built-in list of XLA flags and batch sizes (each child measures ``trainer:scan`` and
``torch`` side by side, so each child's ratio is normalised by its own torch time).

    PYTHONPATH=. python benchmarks/update_step.py                     # full comparison
    PYTHONPATH=. python benchmarks/update_step.py --quick             # smoke run
    PYTHONPATH=. python benchmarks/update_step.py --sweep             # XLA flags / batch sweep
    PYTHONPATH=. python benchmarks/update_step.py --xla-flags=--xla_cpu_use_xnnpack=true --variants trainer:scan torch
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import time

DEFAULT_VARIANTS = [
    "trainer:single", "trainer:scan", "trainer:cond", "patch:scan",
    "linen:single", "linen:scan",
    "cvjp:single", "cvjp:scan", "cvjp:cond",
    "nchw:scan", "bf16:scan",
    "torch", "torch-1t", "torch-1t-cl", "torch-1t-bf16", "torch-compile", "torch-1t-compile",
]

# (label, XLA_FLAGS, extra args) for --sweep.
SWEEP = [
    ("default", "", []),
    ("no multi-thread eigen", "--xla_cpu_multi_thread_eigen=false", []),
    ("xnnpack", "--xla_cpu_use_xnnpack=true", []),
    ("xnn fusion dot", "--xla_cpu_experimental_xnn_fusion_type=dot", []),
    ("xnn fusion dot,eltwise,reduce", "--xla_cpu_experimental_xnn_fusion_type=dot,eltwise,reduce", []),
    ("xnn graph fusion greedy", "--xla_cpu_experimental_xnn_graph_fusion_mode=XNN_GRAPH_FUSION_MODE_GREEDY", []),
    ("ynn fusion dot", "--xla_cpu_experimental_ynn_fusion_type=dot", []),
    ("onednn", "--xla_cpu_use_onednn=true", []),
    ("onednn fusion dot", "--xla_cpu_use_onednn=true --xla_cpu_experimental_onednn_fusion_type=dot", []),
    ("onednn custom call", "--xla_cpu_use_onednn=true --xla_cpu_experimental_onednn_custom_call=true", []),
    ("fast math", "--xla_cpu_enable_fast_math=true", []),
    ("prefer vector width 512", "--xla_cpu_prefer_vector_width=512", []),
    ("legacy runtime (thunks off)", "--xla_cpu_use_thunk_runtime=false", []),
    ("no fusion emitters", "--xla_cpu_use_fusion_emitters=false", []),
    ("batch 64 (default flags)", "", ["--batch", "64"]),
    ("batch 128 (default flags)", "", ["--batch", "128"]),
    ("1 thread (taskset, torch 1 thread)", "", ["--threads", "1", "--taskset", "0"]),
]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variants", nargs="+", default=None, help=f"default: {' '.join(DEFAULT_VARIANTS)}")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--scan-k", type=int, default=16, help="updates per lax.scan call")
    p.add_argument("--linen-scan-k", type=int, default=4, help="K for linen:scan / linen:cond (slow on XLA CPU)")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--block-s", type=float, default=1.5, help="seconds per variant per round (at least one call)")
    p.add_argument("--threads", type=int, default=os.cpu_count(), help="torch.set_num_threads")
    p.add_argument("--taskset", default=None, help="pin this process to these CPUs (e.g. '0'): limits XLA's threads too")
    p.add_argument("--xla-flags", default=None, help="XLA_FLAGS for this run (set before jax is imported)")
    p.add_argument("--compile-timeout", type=float, default=240.0, help="seconds allowed for torch.compile")
    p.add_argument("--sweep", action="store_true", help="run the built-in XLA flag / batch sweep in child processes")
    p.add_argument("--sweep-only", nargs="+", default=None, help="only the sweep settings whose label contains one of these")
    p.add_argument("--quick", action="store_true", help="smoke run: 2 rounds, short blocks, fewer variants")
    p.add_argument("--json", default=None, help="also write results as JSON to this path")
    args = p.parse_args(argv)
    if args.quick:
        args.rounds, args.block_s, args.scan_k = 2, 0.3, 4
        if args.variants is None:
            args.variants = ["trainer:single", "trainer:scan", "patch:scan", "torch", "torch-1t"]
    if args.variants is None:
        args.variants = list(DEFAULT_VARIANTS)
    return args


# Parsed before jax is imported, since XLA_FLAGS is read then; when imported as a module (e.g. by
# train_sps.py for make_torch_dqn) nothing is parsed.
ARGS = parse_args() if __name__ == "__main__" else None
if ARGS is not None and ARGS.taskset is not None:
    os.sched_setaffinity(0, {int(c) for c in ARGS.taskset.split(",")})
if ARGS is not None and ARGS.xla_flags is not None:
    os.environ["XLA_FLAGS"] = ARGS.xla_flags

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import flax.linen as nn  # noqa: E402
import numpy as np  # noqa: E402

from train.network import NatureQNetwork, PatchConv, ShiftConv  # noqa: E402
from train.update import make_optimizer, make_update  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import harness  # noqa: E402
from machine import cpu_model  # noqa: E402

NUM_ACTIONS = 3
LR, ADAM_EPS, MAX_GRAD_NORM, HUBER, GAMMA, N_STEP = 1e-4, 1.5e-4, 10.0, 1.0, 0.99, 3


# ----------------------------------------------------------------------------------------------
# Machine facts
# ----------------------------------------------------------------------------------------------

def machine_facts() -> dict:
    facts = {"nproc": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)), "cpu": cpu_model(),
             "python": platform.python_version(), "jax": jax.__version__, "XLA_FLAGS": os.environ.get("XLA_FLAGS", "")}
    try:
        import flax
        import optax
        facts["flax"], facts["optax"] = flax.__version__, optax.__version__
    except ImportError:
        pass
    try:
        import torch
        facts["torch"] = torch.__version__
    except ImportError:
        facts["torch"] = "unavailable"
    return facts


# ----------------------------------------------------------------------------------------------
# JAX networks
# ----------------------------------------------------------------------------------------------


class LinenConv(nn.Module):
    """``flax.linen.Conv`` (XLA convolutions, NHWC) as a ``NatureQNetwork`` conv."""

    features: int
    kernel_size: int
    stride: int

    @nn.compact
    def __call__(self, x):
        k, s = self.kernel_size, self.stride
        return nn.Conv(self.features, (k, k), (s, s), padding="VALID")(x)


LinenQNetwork = functools.partial(NatureQNetwork, convs=(LinenConv,) * 3)


def _patch_conv(x, kernel, bias, k, s, dtype):
    """PatchConv's computation on an already space-to-depth-folded input (B, hs, ws, s*s*c)."""
    *lead, hs, ws, _ = x.shape
    c, f = kernel.shape[2], kernel.shape[3]
    t = k // s
    oh, ow = hs - t + 1, ws - t + 1
    taps = [x[..., a:a + oh, b:b + ow, :] for a in range(t) for b in range(t)]
    patches = jnp.concatenate(taps, axis=-1)
    folded = kernel.reshape(t, s, t, s, c, f).transpose(0, 2, 1, 3, 4, 5).reshape(k * k * c, f)
    out = jnp.matmul(patches.astype(dtype), folded.astype(dtype), preferred_element_type=jnp.float32)
    return out + bias


def _space_to_depth_nhwc(x, s):
    *lead, h, w, c = x.shape
    x = x.reshape(*lead, h // s, s, w // s, s, c)
    return jnp.moveaxis(x, -4, -3).reshape(*lead, h // s, w // s, s * s * c)


class FastPatchQNetwork(nn.Module):
    """PatchConv network, same params as NatureQNetwork; ``nchw``: first fold straight from the
    (B, C, H, W) frames, 1/255 folded into the first kernel; ``dtype``: matmul operand dtype."""

    num_actions: int
    nchw_input: bool = True
    dtype: object = jnp.float32

    @nn.compact
    def __call__(self, obs):
        layers = [(32, 8, 4), (64, 4, 2), (64, 3, 1)]
        if self.nchw_input:
            b, c, h, w = obs.shape
            s = 4
            x = obs.reshape(b, c, h // s, s, w // s, s).transpose(0, 2, 4, 3, 5, 1)  # (b, hs, ws, dy, dx, c)
            x = x.reshape(b, h // s, w // s, s * s * c).astype(jnp.float32)
            scale = 1.0 / 255.0
        else:
            x = jnp.moveaxis(obs, -3, -1).astype(jnp.float32) / 255.0
            c = x.shape[-1]
            x = _space_to_depth_nhwc(x, 4)
            scale = 1.0
        for i, (f, k, s) in enumerate(layers):
            if i > 0:
                c = x.shape[-1]
                x = _space_to_depth_nhwc(x, s) if s > 1 else x
            kernel = self.param(f"PatchConv_{i}_kernel", nn.initializers.lecun_normal(), (k, k, c, f))
            bias = self.param(f"PatchConv_{i}_bias", nn.initializers.zeros, (f,))
            x = nn.relu(_patch_conv(x, kernel * scale if i == 0 else kernel, bias, k, s, self.dtype))
        x = x.reshape(x.shape[0], -1)
        x = nn.relu(nn.Dense(512, dtype=self.dtype)(x).astype(jnp.float32))
        return nn.Dense(self.num_actions)(x)


_DN = ("NHWC", "HWIO", "NHWC")


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def canonical_conv(x, w, s):
    """VALID strided NHWC/HWIO ``lax.conv`` whose VJP is written as two more *canonical*
    (b01f_01io->b01f) convolutions: XLA CPU then runs all three on its fast conv path (YNNPACK)
    inside ``lax.scan`` too. Autodiff's own weight gradient is a convolution with dim_labels
    f01b_i01o->01bf, which XLA canonicalises outside a loop but, in a while body, leaves to its slow
    generic loop emitter (~0.9 s per update)."""
    return jax.lax.conv_general_dilated(x, w, (s, s), "VALID", dimension_numbers=_DN)


def _canonical_conv_fwd(x, w, s):
    return canonical_conv(x, w, s), (x, w)


def _canonical_conv_bwd(s, res, g):
    x, w = res
    k = w.shape[0]
    # dW[kh, kw, c, f] = sum_{b,i,j} x[b, s*i + kh, s*j + kw, c] g[b, i, j, f]: a conv of x as
    # (N=c, H, W, C=b) with g as an (oh, ow, I=b, O=f) kernel dilated by s.
    dw = jax.lax.conv_general_dilated(x.transpose(3, 1, 2, 0), g.transpose(1, 2, 0, 3), (1, 1), "VALID",
                                      rhs_dilation=(s, s), dimension_numbers=_DN).transpose(1, 2, 0, 3)
    # dX: g dilated by s, fully padded, against the flipped kernel with in/out swapped.
    wt = jnp.flip(w, (0, 1)).transpose(0, 1, 3, 2)
    dx = jax.lax.conv_general_dilated(g, wt, (1, 1), ((k - 1, k - 1), (k - 1, k - 1)), lhs_dilation=(s, s),
                                      dimension_numbers=_DN)
    if dx.shape != x.shape:  # VALID windows that do not reach the end: pad the unseen border with 0
        dx = jnp.pad(dx, [(0, a - b) for a, b in zip(x.shape, dx.shape)])
    return dx, dw


canonical_conv.defvjp(_canonical_conv_fwd, _canonical_conv_bwd)


class CanonicalConv(nn.Module):
    features: int
    kernel_size: int
    stride: int

    @nn.compact
    def __call__(self, x):
        k = self.kernel_size
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (k, k, x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        return canonical_conv(x, kernel, self.stride) + bias


# The Nature CNN with ``canonical_conv`` (lax.conv + hand-written canonical VJP), NHWC.
CanonicalConvQNetwork = functools.partial(NatureQNetwork, convs=(CanonicalConv,) * 3)


# Networks that differ from the trainer's only in how each of the three layers is computed.
LAYER_MIXES = {
    "patch": (PatchConv,) * 3,  # the trainer's network before ShiftConv
    "shift": (ShiftConv,) * 3,  # the trainer's but for layer 1, which moves the frames channels-last first
    "shift1-patch": (ShiftConv, PatchConv, PatchConv),
    "shift1-cvjp": (ShiftConv, CanonicalConv, CanonicalConv),
    "shift12-patch": (ShiftConv, ShiftConv, PatchConv),
    "shift12-cvjp": (ShiftConv, ShiftConv, CanonicalConv),
}


def make_network(name):
    if name == "cvjp":
        return CanonicalConvQNetwork(num_actions=NUM_ACTIONS)
    if name == "trainer":
        return NatureQNetwork(num_actions=NUM_ACTIONS)
    if name in LAYER_MIXES:
        return NatureQNetwork(num_actions=NUM_ACTIONS, convs=LAYER_MIXES[name])
    if name == "linen":
        return LinenQNetwork(num_actions=NUM_ACTIONS)
    if name == "nchw":
        return FastPatchQNetwork(num_actions=NUM_ACTIONS, nchw_input=True)
    if name == "bf16":
        return FastPatchQNetwork(num_actions=NUM_ACTIONS, nchw_input=False, dtype=jnp.bfloat16)
    raise ValueError(f"unknown network {name!r}")


def make_batches(rng: np.random.Generator, k: int, batch: int) -> dict:
    """``k`` batches stacked on axis 0, as train/buffer.sample returns them."""
    return {
        "obs": rng.integers(0, 256, (k, batch, 4, 84, 84), dtype=np.uint8),
        "next_obs": rng.integers(0, 256, (k, batch, 4, 84, 84), dtype=np.uint8),
        "actions": rng.integers(0, NUM_ACTIONS, (k, batch), dtype=np.int32),
        "returns": rng.normal(0, 0.1, (k, batch)).astype(np.float32),
        "discounts": np.where(rng.random((k, batch)) < 0.05, 0.0, GAMMA**N_STEP).astype(np.float32),
    }


class JaxVariant:
    def __init__(self, name, batches_np, scan_k):
        self.name = name
        net_name, self.mode = name.split(":")
        network = make_network(net_name)
        optimizer = make_optimizer(LR, ADAM_EPS, MAX_GRAD_NORM)
        update = make_update(network.apply, optimizer, True, HUBER)
        b = batches_np["obs"].shape[1]
        params = network.init(jax.random.PRNGKey(0), jnp.zeros((1, 4, 84, 84), jnp.uint8))
        self.carry = (params, jax.tree_util.tree_map(jnp.copy, params), optimizer.init(params))
        self.k = 1 if self.mode == "single" else scan_k
        if self.mode == "single":
            self.batches = [jax.tree_util.tree_map(lambda x, i=i: jnp.asarray(x[i]), batches_np) for i in range(len(batches_np["obs"]))]

            def fn(carry, batch):
                p, t, o = carry
                p, o, loss, _ = update(p, t, o, batch)
                return (p, t, o), loss
        else:
            kk = self.k
            self.batches = [jax.tree_util.tree_map(lambda x: jnp.asarray(x[:kk]), batches_np)]

            if self.mode == "scan":
                def body(carry, batch):
                    p, t, o = carry
                    p, o, loss, _ = update(p, t, o, batch)
                    return (p, t, o), loss
            elif self.mode == "cond":
                def body(carry, batch):
                    p, t, o, n = carry
                    ready = n >= 0  # traced: always true, as after learning_starts

                    def do(learner):
                        p, t, o, n = learner
                        p, o, loss, _ = update(p, t, o, batch)
                        n = n + 1
                        copy = n % 2000 == 0
                        t = jax.tree_util.tree_map(lambda a, b: jnp.where(copy, a, b), p, t)
                        return (p, t, o, n), loss

                    return jax.lax.cond(ready, do, lambda l: (l, jnp.float32(jnp.nan)), (p, t, o, n))

                self.carry = self.carry + (jnp.int32(1),)
            else:
                raise ValueError(f"unknown mode {self.mode!r}")

            def fn(carry, batches):
                return jax.lax.scan(body, carry, batches)

        self.batch_size = b
        t0 = time.perf_counter()
        self.compiled = jax.jit(fn, donate_argnums=0).lower(self.carry, self.batches[0]).compile()
        self.compile_s = time.perf_counter() - t0
        self.i = 0
        t0 = time.perf_counter()
        self.call()
        self.first_call_s = time.perf_counter() - t0

    def call(self):
        batch = self.batches[self.i % len(self.batches)]
        self.i += 1
        self.carry, loss = self.compiled(self.carry, batch)
        jax.block_until_ready((self.carry, loss))
        return loss


def make_torch_dqn(num_actions, channels_last=False, bf16=False):
    """The same DQN update in PyTorch: ``(online, target, optimizer, update)`` with
    ``update(obs, next_obs, actions, returns, discounts) -> loss`` (uint8 NCHW obs, int64 actions):
    Double DQN targets ``returns + discounts * Q_target(s', argmax_a Q_online(s', a))``, Huber loss
    (delta 1), clip_grad_norm 10, Adam(lr 1e-4, eps 1.5e-4)."""
    import torch
    import torch.nn as tnn
    import torch.nn.functional as F

    def qnet():
        return tnn.Sequential(
            tnn.Conv2d(4, 32, 8, 4), tnn.ReLU(), tnn.Conv2d(32, 64, 4, 2), tnn.ReLU(),
            tnn.Conv2d(64, 64, 3, 1), tnn.ReLU(), tnn.Flatten(), tnn.Linear(3136, 512), tnn.ReLU(),
            tnn.Linear(512, num_actions))

    online, target = qnet(), qnet()
    target.load_state_dict(online.state_dict())
    if channels_last:
        online, target = online.to(memory_format=torch.channels_last), target.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(online.parameters(), lr=LR, eps=ADAM_EPS)

    def prep(x):
        x = x.float() / 255.0
        return x.contiguous(memory_format=torch.channels_last) if channels_last else x

    def update(obs, next_obs, actions, returns, discounts):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            with torch.no_grad():
                nxt = prep(next_obs)
                q_next_target = target(nxt).float()
                best = online(nxt).argmax(dim=1)
                targets = returns + discounts * q_next_target.gather(1, best[:, None])[:, 0]
            q = online(prep(obs)).float()
        q_taken = q.gather(1, actions[:, None])[:, 0]
        loss = F.huber_loss(q_taken, targets, delta=HUBER)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        tnn.utils.clip_grad_norm_(online.parameters(), MAX_GRAD_NORM)
        opt.step()
        return loss.detach()

    return online, target, opt, update


class TorchVariant:
    def __init__(self, name, batches_np, threads, compile_timeout):
        import torch

        self.name = name
        self.k = 1
        self.torch = torch
        if name.startswith("torch-1t"):
            threads = 1
        self.threads = threads
        torch.set_num_threads(threads)
        torch.manual_seed(0)
        channels_last = "-cl" in name
        bf16 = "bf16" in name

        online, target, opt, update = make_torch_dqn(NUM_ACTIONS, channels_last=channels_last, bf16=bf16)
        self.batches = []
        for i in range(len(batches_np["obs"])):
            bt = {k: torch.from_numpy(np.ascontiguousarray(v[i])) for k, v in batches_np.items()}
            bt["actions"] = bt["actions"].long()
            self.batches.append(bt)
        self.batch_size = batches_np["obs"].shape[1]

        self.update = update
        self.compile_s = 0.0
        if "compile" in name:
            import signal

            def on_alarm(signum, frame):
                raise TimeoutError(f"torch.compile took longer than {compile_timeout:.0f} s")

            old = signal.signal(signal.SIGALRM, on_alarm)
            signal.alarm(int(compile_timeout))
            try:
                t0 = time.perf_counter()
                self.update = torch.compile(update)
                for _ in range(3):  # compiles forward/backward graphs and the optimizer step
                    self.call()
                self.compile_s = time.perf_counter() - t0
            finally:
                signal.alarm(0)
                signal.signal(signal.SIGALRM, old)
        self.i = 0
        t0 = time.perf_counter()
        self.call()
        self.first_call_s = time.perf_counter() - t0
        for _ in range(2):
            self.call()

    def prepare(self):
        self.torch.set_num_threads(self.threads)

    def call(self):
        b = self.batches[getattr(self, "i", 0) % len(self.batches)]
        self.i = getattr(self, "i", 0) + 1
        return self.update(b["obs"], b["next_obs"], b["actions"], b["returns"], b["discounts"])


def timed_updates(variant):
    """The variant as a harness system: one call, returning the updates it made (its thread setting
    applied first, as another variant of the round may have changed it)."""
    def call():
        if hasattr(variant, "prepare"):
            variant.prepare()
        variant.call()
        return variant.k

    return call


def check_canonical_conv():
    """Max relative error of canonical_conv's gradients against autodiff of lax.conv, per layer."""
    errs = []
    for shape, k, s, f in [((2, 84, 84, 4), 8, 4, 32), ((2, 20, 20, 32), 4, 2, 64), ((2, 9, 9, 64), 3, 1, 64)]:
        x = jax.random.normal(jax.random.PRNGKey(1), shape)
        w = jax.random.normal(jax.random.PRNGKey(2), (k, k, shape[-1], f))
        ref = lambda x, w: jnp.sum(jnp.sin(jax.lax.conv_general_dilated(x, w, (s, s), "VALID", dimension_numbers=_DN)))
        mine = lambda x, w: jnp.sum(jnp.sin(canonical_conv(x, w, s)))
        for a, b in zip(jax.grad(mine, (0, 1))(x, w), jax.grad(ref, (0, 1))(x, w)):
            errs.append(float(jnp.abs(a - b).max() / jnp.abs(b).max()))
    return max(errs)


def run_benchmark(args) -> dict:
    facts = machine_facts()
    print("machine:", json.dumps(facts))
    print(f"batch {args.batch}, scan K {args.scan_k} (linen {args.linen_scan_k}), rounds {args.rounds}, "
          f"~{args.block_s} s per variant per round, torch threads {args.threads}")
    if any(v.startswith("cvjp:") for v in args.variants):
        print(f"canonical_conv gradients vs autodiff of lax.conv: max relative error {check_canonical_conv():.1e}")
    rng = np.random.default_rng(0)
    batches_np = make_batches(rng, max(args.scan_k, args.linen_scan_k, 4), args.batch)
    variants, skipped = [], {}
    for name in args.variants:
        try:
            if name.startswith("torch"):
                v = TorchVariant(name, batches_np, args.threads, args.compile_timeout)
            else:
                k = args.linen_scan_k if name.startswith("linen:") else args.scan_k
                v = JaxVariant(name, batches_np, k)
        except Exception as e:  # noqa: BLE001 -- report and go on without the variant
            msg = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"[:200]
            print(f"  {name:16s} SKIPPED ({msg})", flush=True)
            skipped[name] = msg
            continue
        variants.append(v)
        print(f"  {name:16s} compile {v.compile_s:7.2f} s   first call {v.first_call_s * 1e3:9.1f} ms", flush=True)
    samples = harness.interleave({v.name: timed_updates(v) for v in variants}, args.rounds, block_s=args.block_s,
                                 warm_up=False, unit_format="{:.1f}/s")
    # (seconds per update, own cores, other cores) per round
    results = {name: [(x.wall / x.units, x.cores, x.other) for x in rounds] for name, rounds in samples.items()}

    # The torch reference per round: eager f32 NCHW, the faster of nproc threads ('torch') and one
    # thread ('torch-1t') in that round (on a loaded machine OpenMP threads that lose their core stall).
    refs = [n for n in ("torch", "torch-1t") if n in results]
    ref_times = [min(results[n][r][0] for n in refs) for r in range(args.rounds)] if refs else None
    ref = refs[0] if refs else None
    rows = {}
    for v in variants:
        per = [x[0] for x in results[v.name]]
        row = {"ms_median": statistics.median(per) * 1e3, "ms_best": min(per) * 1e3,
               "own_cores": statistics.mean(x[1] for x in results[v.name]),
               "other_cores": statistics.mean(x[2] for x in results[v.name]),
               "compile_s": v.compile_s, "first_call_ms": v.first_call_s * 1e3, "k": v.k}
        if ref:
            row["vs_torch"] = statistics.median(a[0] / b for a, b in zip(results[v.name], ref_times))
        rows[v.name] = row
    print()
    print(f"{'variant':16s} {'K':>3s} {'compile s':>9s} {'ms/update':>10s} {'best':>8s} {'/torch':>7s} {'cores':>5s} {'other':>5s}")
    for name, row in rows.items():
        vs = f"{row['vs_torch']:7.2f}" if "vs_torch" in row else "      -"
        print(f"{name:16s} {row['k']:3d} {row['compile_s']:9.2f} {row['ms_median']:10.2f} {row['ms_best']:8.2f} {vs} "
              f"{row['own_cores']:5.2f} {row['other_cores']:5.2f}")
    for name, msg in skipped.items():
        print(f"{name:16s} skipped: {msg}")
    out = {"facts": facts, "batch": args.batch, "rows": rows, "skipped": skipped}
    if ref:
        out["torch_ref_ms"] = statistics.median(ref_times) * 1e3
    if "trainer:scan" in rows and ref:
        out["ratio"] = rows["trainer:scan"]["vs_torch"]
        print(f"\n(ms/update = median over rounds; /torch = median over rounds of the ratio to the torch reference of the "
              f"same round: the faster of {' and '.join(refs)} (eager f32), median {out['torch_ref_ms']:.2f} ms; "
              f"cores = CPU time of this process / wall; other = CPU use of the rest of the machine)")
        for name in ("patch:scan", "cvjp:scan", "torch-compile", "torch-1t-compile"):
            if name in rows:
                print(f"{name} / torch reference: {rows[name]['vs_torch']:.2f}")
        comp = [n for n in ("torch-compile", "torch-1t-compile") if n in results]
        if comp:
            best = [min(results[n][r][0] for n in comp) for r in range(args.rounds)]
            out["ratio_vs_compile"] = statistics.median(a[0] / b for a, b in zip(results["trainer:scan"], best))
            print(f"ratio jax/torch.compile (trainer:scan over the faster compiled torch): {out['ratio_vs_compile']:.2f}")
        print(f"ratio jax/torch: {out['ratio']:.2f}")
    return out


def run_sweep(args) -> dict:
    print(f"XLA flag / batch sweep: each child runs trainer:scan, cvjp:scan and torch (torch-1t) side by side "
          f"({args.rounds} rounds x {args.block_s} s); 'jax/torch' is normalised by the child's own torch time.")
    base = [sys.executable, os.path.abspath(__file__), "--variants", "trainer:scan", "cvjp:scan", "torch", "torch-1t",
            "--rounds", str(args.rounds), "--block-s", str(args.block_s), "--scan-k", str(args.scan_k)]
    rows = []
    for label, flags, extra in SWEEP:
        if args.sweep_only and not any(w in label for w in args.sweep_only):
            continue
        path = f"/tmp/update_step_sweep_{os.getpid()}.json"
        cmd = base + [f"--xla-flags={flags}", "--json", path] + extra
        if "--threads" not in extra:
            cmd += ["--threads", str(args.threads)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0 or not os.path.exists(path):
            err = (proc.stderr.strip().splitlines() or ["?"])[-1][:150]
            print(f"  {label:36s} FAILED: {err}", flush=True)
            rows.append({"label": label, "flags": flags, "error": err})
            continue
        with open(path) as f:
            res = json.load(f)
        os.remove(path)
        jr, tr = res["rows"].get("trainer:scan"), res["rows"].get("torch")
        if jr is None or tr is None:
            print(f"  {label:36s} FAILED: {res.get('skipped')}", flush=True)
            rows.append({"label": label, "flags": flags, "error": str(res.get("skipped"))})
            continue
        b = res["batch"]
        cr = res["rows"].get("cvjp:scan", {})
        row = {"label": label, "flags": flags, "batch": b, "jax_ms": jr["ms_median"], "torch_ms": res["torch_ref_ms"],
               "ratio": jr["vs_torch"], "compile_s": jr["compile_s"], "other": jr["other_cores"],
               "cvjp_ms": cr.get("ms_median", float("nan")), "cvjp_ratio": cr.get("vs_torch", float("nan"))}
        rows.append(row)
        print(f"  {label:36s} batch {b:3d}  trainer {row['jax_ms']:7.1f} ms ({row['ratio']:5.2f})  cvjp {row['cvjp_ms']:7.1f} ms "
              f"({row['cvjp_ratio']:5.2f})  torch {row['torch_ms']:7.1f} ms  compile {row['compile_s']:5.1f} s  "
              f"other {row['other']:.2f}  ({wall:.0f} s)", flush=True)
    print()
    print(f"{'setting':36s} {'batch':>5s} {'trainer':>8s} {'/torch':>6s} {'cvjp ms':>8s} {'/torch':>6s} {'torch ms':>8s} "
          f"{'us/sample':>15s} {'compile s':>9s} {'other':>5s}")
    for row in rows:
        if "error" in row:
            print(f"{row['label']:36s} failed: {row['error']}")
            continue
        print(f"{row['label']:36s} {row['batch']:5d} {row['jax_ms']:8.1f} {row['ratio']:6.2f} {row['cvjp_ms']:8.1f} "
              f"{row['cvjp_ratio']:6.2f} {row['torch_ms']:8.1f} {row['jax_ms'] * 1e3 / row['batch']:15.0f} "
              f"{row['compile_s']:9.1f} {row['other']:5.2f}")
    print("(ms = per update, median over rounds; /torch = median per-round ratio to the child's own torch reference; "
          "other = CPU use of the rest of the machine, cores)")
    return {"sweep": rows}


def main():
    args = ARGS
    out = run_sweep(args) if args.sweep else run_benchmark(args)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
