#!/usr/bin/env python3
"""The same tree network in PyTorch, for timing against handtree (tch) on the same machine.

Reads the JSON structure `handtree bench` writes (TreeNet::describe), builds an equivalent
nn.Module (conv 3x3 + ReLU + 2x2 max-pool blocks, leaf convs, FC heads with dropout, fusion),
and times a training step (forward, summed squared error of the global pose, backward, SGD with
momentum and weight decay) and a batch-1 forward pass. Prints JSON. Not part of the tests.

    .venv/bin/python scripts/reference_pytorch.py --structure out/bench/cpu.json --batch 32
    .venv/bin/python scripts/reference_pytorch.py --structure out/bench/cpu.json --precision bf16 --skip-latency

Latency is always measured in fp32 (batch-1 inference in bf16 is slower on this CPU).
"""
import argparse
import json
import statistics
import time

import torch
from torch import nn


class Hidden(nn.Module):
    def __init__(self, cin, hidden, dropout):
        super().__init__()
        self.fc1, self.fc2, self.dropout = nn.Linear(cin, hidden), nn.Linear(hidden, hidden), dropout

    def forward(self, x):
        x = torch.relu(self.fc1(x))
        x = nn.functional.dropout(x, self.dropout, self.training)
        return torch.relu(self.fc2(x))


class TreeNet(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.d = d
        self.blocks = nn.ModuleList()
        for n in d["nodes"]:
            convs, c = nn.ModuleList(), n["in"]
            for o in n["channels"]:
                convs.append(nn.Conv2d(c, o, 3, padding=1))
                c = o
            self.blocks.append(convs)
        self.leaf_convs = nn.ModuleList(nn.Conv2d(l["in"], l["feature"], l["kernel"]) for l in d["leaves"])
        h, f = d["hidden"], d["leaves"][0]["feature"]
        self.local, self.glob, self.quat = nn.ModuleDict(), nn.ModuleDict(), nn.ModuleDict()
        for head in d["heads"]:
            p = head["part"]
            if head["local"]:
                self.local[p] = nn.Sequential(Hidden(f, h, d["dropout"]), nn.Linear(h, head["local"]))
            if head["global"]:
                self.glob[p] = Hidden(f, h, d["dropout"])
            if head["quaternion"]:
                self.quat[p] = nn.ModuleList([nn.Linear(f, h), nn.Linear(h, 4)])
        fu = d["fusion"]
        self.fusion = nn.Sequential(nn.Dropout(d["dropout"]), nn.Linear(fu["in"], fu["hidden"]), nn.ReLU(), nn.Linear(fu["hidden"], fu["out"])) if fu else None

    def forward(self, x):
        maps = []
        for n, convs in zip(self.d["nodes"], self.blocks):
            y = x if n["parent"] is None else maps[n["parent"]]
            for c in convs:
                y = nn.functional.max_pool2d(torch.relu(c(y)), 2)
            maps.append(y)
        feats = [torch.relu(c(maps[l["node"]])).flatten(1) for l, c in zip(self.d["leaves"], self.leaf_convs)]
        local, fused, q = {}, [], None
        for head in self.d["heads"]:
            p, f = head["part"], feats[head["leaf"]]
            if p in self.local:
                local[p] = self.local[p](f)
            if p in self.glob:
                fused.append(self.glob[p](f))
            if p in self.quat:
                qf = torch.relu(self.quat[p][0](f))
                q = self.quat[p][1](qf)
                q = q / q.norm(dim=1, keepdim=True).clamp_min(1e-8)
                fused.append(qf)
        glob = self.fusion(torch.cat(fused, 1)) if self.fusion is not None else None
        return local, q, glob


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--structure", required=True)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--precision", choices=["fp32", "bf16"], default="fp32",
                    help="training arithmetic: bf16 is CPU autocast with channels_last (the field's fast recipe)")
    ap.add_argument("--skip-latency", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    d = json.load(open(args.structure))
    s = d["input_size"]
    net = TreeNet(d)
    opt = torch.optim.SGD(net.parameters(), lr=1e-4, momentum=0.9, weight_decay=0.0005)
    x = torch.randn(args.batch, 1, s, s)
    target = torch.randn(args.batch, 63) * 0.3
    out = {"torch": torch.__version__, "threads": args.threads, "batch": args.batch, "precision": args.precision}
    bf16 = args.precision == "bf16"
    if bf16:
        net = net.to(memory_format=torch.channels_last)
        x = x.to(memory_format=torch.channels_last)
    if d["fusion"]:
        net.train()
        times = []
        for i in range(args.repeats + 3):
            t = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                _, _, g = net(x)
            g = g.float()
            loss = ((g - target) ** 2).sum() / args.batch
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss.item()
            if i >= 3:
                times.append((time.perf_counter() - t) * 1e3)
        out["train_step_ms"] = statistics.median(times)
        out["images_per_s"] = args.batch / (out["train_step_ms"] / 1e3)
    if args.skip_latency:
        print(json.dumps(out))
        return
    net = net.to(memory_format=torch.contiguous_format)
    net.eval()
    one = torch.randn(1, 1, s, s)
    times = []
    with torch.no_grad():
        for i in range(args.repeats + 5):
            t = time.perf_counter()
            _, _, g = net(one)
            float(g[0, 0])
            if i >= 5:
                times.append((time.perf_counter() - t) * 1e3)
    out["latency_ms"] = statistics.median(times)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
