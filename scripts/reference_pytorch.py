#!/usr/bin/env python3
"""The same tree network in PyTorch, for timing against handtree (tch) on the same machine.

Reads the JSON structure `handtree bench` writes (TreeNet::describe), builds the equivalent
nn.Module (scripts/handtree_model.py, random weights), and times a training step (forward,
summed squared error of the global pose, backward, SGD with momentum and weight decay) and a
batch-1 forward pass. Prints JSON. Not part of the tests.

    .venv/bin/python scripts/reference_pytorch.py --structure out/bench/cpu.json --batch 32
    .venv/bin/python scripts/reference_pytorch.py --structure out/bench/cpu.json --precision bf16 --skip-latency

Latency is always measured in fp32 (batch-1 inference in bf16 is slower on this CPU).
"""
import argparse
import json
import statistics
import time

import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from handtree_model import HandTree  # noqa: E402  (the network, with handtree's parameter names)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--structure", required=True)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--precision", choices=["fp32", "bf16"], default="fp32",
                    help="training arithmetic: bf16 is CPU autocast with channels_last (the field's fast recipe)")
    ap.add_argument("--channels-last", action="store_true",
                    help="fp32 in channels_last (NHWC) memory format, as bf16 always is")
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--phases", action="store_true",
                    help="also time the step's phases (forward, loss, zero, backward, step), as the "
                         "step_phases example of handtree-model does")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    d = json.load(open(args.structure))
    s = d["input_size"]
    net = HandTree(d)
    opt = torch.optim.SGD(net.parameters(), lr=1e-4, momentum=0.9, weight_decay=0.0005)
    x = torch.randn(args.batch, 1, s, s)
    target = torch.randn(args.batch, 63) * 0.3
    bf16 = args.precision == "bf16"
    channels_last = bf16 or args.channels_last
    out = {"torch": torch.__version__, "threads": args.threads, "batch": args.batch, "precision": args.precision,
           "channels_last": channels_last}
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
        x = x.to(memory_format=torch.channels_last)
    if d["fusion"]:
        net.train()
        times = []
        phases = {k: [] for k in ("forward", "loss", "zero", "backward", "step")}
        for i in range(args.repeats + 3):
            t = time.perf_counter()
            marks = [t]
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                _, _, g = net(x)
            if args.phases:
                float(g[0, 0].detach())
                marks.append(time.perf_counter())
            g = g.float()
            loss = ((g - target) ** 2).sum() / args.batch
            if args.phases:
                loss.item()
                marks.append(time.perf_counter())
            opt.zero_grad()
            marks.append(time.perf_counter())
            loss.backward()
            marks.append(time.perf_counter())
            opt.step()
            marks.append(time.perf_counter())
            loss.item()
            if i >= 3:
                times.append((time.perf_counter() - t) * 1e3)
                if args.phases:
                    for k, (a, b) in zip(phases, zip(marks, marks[1:])):
                        phases[k].append((b - a) * 1e3)
        out["train_step_ms"] = statistics.median(times)
        if args.phases:
            out["phases_ms"] = {k: round(statistics.median(v), 2) for k, v in phases.items()}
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
