#!/usr/bin/env python3
"""The whole training pipeline as the field's PyTorch repositories build it, for timing against
handtree's on the same folder and machine (`handtree bench` runs it).

A torch DataLoader with worker processes reads an NYU-format folder (`depth_1_*.png`, depth
= G * 256 + B in mm, and `labels_uvd.txt`, 21 joints u v d per line, as `handtree synth`
writes), crops a 300 mm cube around the joints' centre of mass with numpy (the window resized
to S x S by nearest-neighbour sampling), applies the standard augmentation (in-plane rotation,
scale 0.9-1.1, shift +-8 px), normalises depth to the cube and trains the reference tree
(scripts/handtree_model.py) on the global pose's squared error with SGD. Prints JSON.

    .venv/bin/python scripts/reference_pipeline.py --root out/bench/frames --structure out/bench/cpu.json

Needs torch, numpy and Pillow (scripts/setup-torch.sh installs them into .venv).
"""
import argparse
import glob
import json
import math
import os
import sys
import time

import numpy as np
import torch
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from handtree_model import HandTree  # noqa: E402

FX, FY, CX, CY = 588.036865, -587.075073, 320.0, 240.0  # handtree's synthetic camera (NYU's)


class Frames(torch.utils.data.Dataset):
    def __init__(self, root, size, cube):
        self.paths = sorted(glob.glob(os.path.join(root, "depth_1_*.png")))
        self.labels = np.loadtxt(os.path.join(root, "labels_uvd.txt"), dtype=np.float32).reshape(len(self.paths), -1, 3)
        self.size, self.cube = size, cube

    def __len__(self):
        return len(self.paths)

    def __getitem__(self, i):
        rgb = np.asarray(Image.open(self.paths[i]), dtype=np.uint16)
        depth = (rgb[..., 1] << 8 | rgb[..., 2]).astype(np.float32)
        uvd = self.labels[i]
        rng = np.random.default_rng(i)
        angle = rng.uniform(-math.pi, math.pi)
        scale = rng.uniform(0.9, 1.1)
        shift = rng.uniform(-8, 8, size=2)
        cu, cv, cz = uvd[:, 0].mean() + shift[0], uvd[:, 1].mean() + shift[1], uvd[:, 2].mean()
        half_px = self.cube / 2 * FX / cz * scale  # half the cube in pixels at the centre
        s = self.size
        g = (np.arange(s, dtype=np.float32) + 0.5) / s * 2 - 1  # crop grid in [-1, 1]
        gx, gy = np.meshgrid(g, g)
        c, si = math.cos(angle), math.sin(angle)
        u = cu + half_px * (c * gx - si * gy)
        v = cv + half_px * (si * gx + c * gy)
        ui = np.clip(np.round(u).astype(np.int64), 0, depth.shape[1] - 1)
        vi = np.clip(np.round(v).astype(np.int64), 0, depth.shape[0] - 1)
        d = depth[vi, ui]
        d = np.where(d == 0, cz + self.cube / 2, d)
        crop = np.clip((d - cz) / (self.cube / 2), -1, 1).astype(np.float32)
        # Joints in the crop's frame (rotated back), x y z in half-cube units.
        du, dv = (uvd[:, 0] - cu) / half_px, (uvd[:, 1] - cv) / half_px
        jx, jy = c * du + si * dv, -si * du + c * dv
        jz = (uvd[:, 2] - cz) / (self.cube / 2)
        target = np.stack([jx, jy, jz], 1).reshape(-1).astype(np.float32)
        return torch.from_numpy(crop[None]), torch.from_numpy(target)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", required=True)
    ap.add_argument("--structure", required=True)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--precision", choices=["fp32", "bf16"], default="fp32")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    d = json.load(open(args.structure))
    net = HandTree(d)
    bf16 = args.precision == "bf16"
    if bf16:
        net = net.to(memory_format=torch.channels_last)
    opt = torch.optim.SGD(net.parameters(), lr=1e-4, momentum=0.9, weight_decay=0.0005)
    frames = Frames(args.root, d["input_size"], 300.0)
    loader = torch.utils.data.DataLoader(
        frames, batch_size=args.batch, shuffle=True, num_workers=args.workers, drop_last=True,
        persistent_workers=args.workers > 0,
    )
    net.train()
    done, start, warmup = 0, None, 3
    while done < args.steps + warmup:
        for x, y in loader:
            if done == warmup:
                start = time.perf_counter()
            if bf16:
                x = x.to(memory_format=torch.channels_last)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                _, _, g = net(x)
            loss = ((g.float() - y) ** 2).sum() / args.batch
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss.item()
            done += 1
            if done >= args.steps + warmup:
                break
    seconds = time.perf_counter() - start
    print(json.dumps({"torch": torch.__version__, "workers": args.workers, "precision": args.precision,
                      "images_per_s": args.steps * args.batch / seconds, "frames": len(frames)}))


if __name__ == "__main__":
    main()
