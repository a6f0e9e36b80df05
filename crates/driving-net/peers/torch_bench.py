#!/usr/bin/env python3
"""PyTorch peer of `benches/train_step.rs`: times the same networks, same batch and input, at a
given thread count, and prints one JSON object (medians in milliseconds).

    python3 crates/driving-net/peers/torch_bench.py --threads 2 [--steps 20] [--only pilotnet|attention|inference]

Networks (as the Rust bench):
  pilotnet_train_step_b32   PilotNet 3x128x256 (convs 24,36,48 @5x5/2, 64,64 @3x3/1, ReLU), flatten,
                            MLP 256-128-64-1, MSE, backward, AdamW.
  pilotnet_forward_b32      its forward only.
  self_block_step_b32       pre-norm self-attention block, B 32, 64 tokens, d 256, 4 heads,
                            MLP 1024 ReLU, Linear(256->1) head per token, MSE, backward, AdamW.
  cross_block_step_b32      the same with queries from x and keys/values from LN(ctx), ctx 32x64x256.
  pilotnet_b1               inference latency of the PilotNet network, one image (no_grad).
"""
import argparse
import json
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class PilotNet(nn.Module):
    def __init__(self, h=128, w=256):
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv2d(3, 24, 5, 2), nn.ReLU(), nn.Conv2d(24, 36, 5, 2), nn.ReLU(),
            nn.Conv2d(36, 48, 5, 2), nn.ReLU(), nn.Conv2d(48, 64, 3), nn.ReLU(),
            nn.Conv2d(64, 64, 3), nn.ReLU(), nn.Flatten())
        with torch.no_grad():
            n = self.convs(torch.zeros(1, 3, h, w)).shape[1]
        self.head = nn.Sequential(nn.Linear(n, 256), nn.ReLU(), nn.Linear(256, 128), nn.ReLU(),
                                  nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, x):
        return self.head(self.convs(x))


class Attention(nn.Module):
    def __init__(self, d=256, heads=4):
        super().__init__()
        self.h = heads
        self.q, self.k, self.v, self.out = (nn.Linear(d, d) for _ in range(4))

    def forward(self, x, ctx):
        b, n, d = x.shape
        m = ctx.shape[1]
        hd = d // self.h
        q = self.q(x).view(b, n, self.h, hd).transpose(1, 2)
        k = self.k(ctx).view(b, m, self.h, hd).transpose(1, 2)
        v = self.v(ctx).view(b, m, self.h, hd).transpose(1, 2)
        a = torch.softmax(q @ k.transpose(-1, -2) / hd ** 0.5, -1)
        return self.out((a @ v).transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    def __init__(self, cross, d=256, heads=4, hidden=1024):
        super().__init__()
        self.cross = cross
        self.norm1, self.norm2, self.norm_kv = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = Attention(d, heads)
        self.fc1, self.fc2 = nn.Linear(d, hidden), nn.Linear(hidden, d)
        self.head = nn.Linear(d, 1)

    def forward(self, x, ctx=None):
        h = self.norm1(x)
        kv = self.norm_kv(ctx) if self.cross else h
        x = x + self.attn(h, kv)
        x = x + self.fc2(F.relu(self.fc1(self.norm2(x))))
        return self.head(x)


def time_train(net, inputs, y, steps, warmup=3):
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    out = []
    for i in range(steps + warmup):
        t0 = time.perf_counter()
        loss = F.mse_loss(net(*inputs), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i >= warmup:
            out.append(time.perf_counter() - t0)
    return out


def time_infer(net, inputs, steps, warmup=3):
    out = []
    with torch.no_grad():
        for i in range(steps + warmup):
            t0 = time.perf_counter()
            net(*inputs)
            if i >= warmup:
                out.append(time.perf_counter() - t0)
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--only", choices=["pilotnet", "attention", "inference"], default=None)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    samples = {}
    if a.only in (None, "pilotnet"):
        net = PilotNet()
        x, y = torch.randn(32, 3, 128, 256), torch.randn(32, 1)
        samples["pilotnet_train_step_b32"] = time_train(net, (x,), y, a.steps)
        samples["pilotnet_forward_b32"] = time_infer(net, (x,), a.steps)
    if a.only in (None, "attention"):
        x, ctx, y = torch.randn(32, 64, 256), torch.randn(32, 64, 256), torch.randn(32, 64, 1)
        samples["self_block_step_b32"] = time_train(Block(False), (x,), y, a.steps)
        samples["cross_block_step_b32"] = time_train(Block(True), (x, ctx), y, a.steps)
    if a.only in (None, "inference"):
        samples["pilotnet_b1"] = time_infer(PilotNet(), (torch.randn(1, 3, 128, 256),), 5 * a.steps)
    print(json.dumps({
        "peer": "torch",
        "version": torch.__version__,
        "threads": torch.get_num_threads(),
        "mkldnn": torch.backends.mkldnn.is_available(),
        "median_ms": {k: 1e3 * statistics.median(v) for k, v in samples.items()},
        "min_ms": {k: 1e3 * min(v) for k, v in samples.items()},
        "steps": a.steps,
    }, indent=1))


if __name__ == "__main__":
    main()
