#!/usr/bin/env python3
"""A handtree pose network as a PyTorch nn.Module, from `handtree export --format safetensors`.

The file's metadata holds the network's structure (`structure`, as TreeNet::describe writes it)
and the run's config; the tensors hold the fp32 weights under the module's own parameter names,
so `load_state_dict` is strict. Evaluation mode reproduces handtree's outputs (half-cube units
relative to the crop centre): `global` [B, 3J] where the model has the fusion network, `local`
{part: [B, 3m]} and `quaternion` [B, 4].

    from handtree_model import load
    net = load("runs/demo.safetensors")          # eval mode
    local, quaternion, global_pose = net(crops)   # crops: [B, 1, S, S] float32

As a script, it runs a raw float32 input file through the network and prints the outputs as
JSON (what handtree's tests compare with libtorch):

    python scripts/handtree_model.py WEIGHTS.safetensors --input crops.f32 --batch 3

Needs only torch (the safetensors file is read here, without the safetensors package).
"""
import argparse
import json
import struct
import sys

import torch
from torch import nn

DTYPES = {"F32": torch.float32}


def read_safetensors(path):
    """(tensors by name, metadata) of a safetensors file."""
    with open(path, "rb") as f:
        raw = f.read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    metadata = header.pop("__metadata__", {})
    data = memoryview(raw)[8 + n :]
    tensors = {}
    for name, info in header.items():
        begin, end = info["data_offsets"]
        t = torch.frombuffer(bytearray(data[begin:end]), dtype=DTYPES[info["dtype"]])
        tensors[name] = t.reshape(info["shape"])
    return tensors, metadata


class Hidden(nn.Module):
    """FC, ReLU, dropout, FC, ReLU: the paper's two hidden layers of a head."""

    def __init__(self, cin, hidden, dropout):
        super().__init__()
        self.fc1, self.fc2, self.dropout = nn.Linear(cin, hidden), nn.Linear(hidden, hidden), dropout

    def forward(self, x):
        x = nn.functional.dropout(torch.relu(self.fc1(x)), self.dropout, self.training)
        return torch.relu(self.fc2(x))


class HandTree(nn.Module):
    """The global-to-local tree CNN with handtree's parameter names."""

    def __init__(self, d):
        super().__init__()
        self.d = d
        leaves = {l["node"]: l for l in d["leaves"]}
        self.tree = nn.ModuleDict()
        for i, node in enumerate(d["nodes"]):
            block, c = nn.ModuleDict(), node["in"]
            for k, o in enumerate(node["channels"]):
                block[str(k)] = nn.Conv2d(c, o, 3, padding=1)
                c = o
            if i in leaves:
                block["feature"] = nn.Conv2d(c, leaves[i]["feature"], leaves[i]["kernel"])
            self.tree[node["name"]] = block
        h, f, p = d["hidden"], d["leaves"][0]["feature"], d["dropout"]
        self.heads = nn.ModuleDict()
        for head in d["heads"]:
            m = nn.ModuleDict()
            if head["local"]:
                m["local"], m["local_out"] = Hidden(f, h, p), nn.Linear(h, head["local"])
            if head["global"]:
                m["global"] = Hidden(f, h, p)
            if head["quaternion"] == "paper":  # two hidden layers; a global head beside it
                m["quat"], m["quat2"] = Hidden(f, h, p), nn.Linear(h, 4)
            elif head["quaternion"]:  # "compact": one hidden layer, also fused
                m["quat1"], m["quat2"] = nn.Linear(f, h), nn.Linear(h, 4)
            self.heads[head["part"]] = m
        fu = d["fusion"]
        if fu:
            self.fusion = nn.ModuleDict({"fc": nn.Linear(fu["in"], fu["hidden"]), "out": nn.Linear(fu["hidden"], fu["out"])})
        else:
            self.fusion = None

    def forward(self, x):
        maps = []
        for node in self.d["nodes"]:
            y = x if node["parent"] is None else maps[node["parent"]]
            block = self.tree[node["name"]]
            for k in range(len(node["channels"])):
                y = nn.functional.max_pool2d(torch.relu(block[str(k)](y)), 2)
            maps.append(y)
        feats = [torch.relu(self.tree[self.d["nodes"][l["node"]]["name"]]["feature"](maps[l["node"]])).flatten(1) for l in self.d["leaves"]]
        local, fused, q = {}, [], None
        for head in self.d["heads"]:
            m, f = self.heads[head["part"]], feats[head["leaf"]]
            if "local" in m:
                local[head["part"]] = m["local_out"](m["local"](f))
            if "global" in m:
                fused.append(m["global"](f))
            if "quat2" in m:
                qf = m["quat"](f) if "quat" in m else torch.relu(m["quat1"](f))
                q = m["quat2"](qf)
                q = q / torch.sqrt((q * q).sum(1, keepdim=True) + 1e-12)
                if "quat1" in m:
                    fused.append(qf)
        g = None
        if self.fusion is not None:
            z = nn.functional.dropout(torch.cat(fused, 1), self.d["dropout"], self.training)
            g = self.fusion["out"](torch.relu(self.fusion["fc"](z)))
        return local, q, g


def load(path):
    """The network of a `handtree export --format safetensors` file, weights loaded, in eval mode."""
    tensors, metadata = read_safetensors(path)
    if metadata.get("format") != "handtree":
        raise ValueError(f"{path}: not a handtree export (no 'format: handtree' metadata)")
    net = HandTree(json.loads(metadata["structure"]))
    net.load_state_dict(tensors, strict=True)
    return net.eval()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("weights")
    ap.add_argument("--input", required=True, help="raw little-endian float32 [B, 1, S, S]")
    ap.add_argument("--batch", type=int, required=True)
    args = ap.parse_args()
    net = load(args.weights)
    s = net.d["input_size"]
    with open(args.input, "rb") as f:
        x = torch.frombuffer(bytearray(f.read()), dtype=torch.float32)
    if x.numel() != args.batch * s * s:
        sys.exit(f"{args.input}: {x.numel()} values, expected {args.batch} x 1 x {s} x {s}")
    with torch.no_grad():
        local, q, g = net(x.reshape(args.batch, 1, s, s))
    out = {f"local.{k}": v.tolist() for k, v in local.items()}
    if q is not None:
        out["quaternion"] = q.tolist()
    if g is not None:
        out["global"] = g.tolist()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
