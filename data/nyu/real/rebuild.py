#!/usr/bin/env python3
"""Rebuilds full NYU depth frames from the five published 128x128 crops in data/nyu/samples, so
that six real labelled NYU test frames (the raw frame and five rebuilt ones) can be run through
handtree's user path (`predict`, `eval --model RUN`) as a check beside the synthetic numbers.

The crops are DeepModel's test images (Zhou et al. 2016, preprocessing after DeepPrior):

- the hand centre c is NYU joint 34 (uvd; its depth is its z in mm), which is not among the 14
  evaluated joints of the ground-truth file;
- the box is [floor(u - 150 fx/d), floor(u + 150 fx/d)) x [floor(v - 150 fy/d), ...) in pixels
  (a 300 mm cube projected at the centre's depth; no principal point in the formula), with
  fx 588.03 and fy 587.07;
- depths nearer than d - 150 are clamped to it, farther than d + 150 to it, zeros kept; the box
  is resized to 128 (the longer side; aspect kept, centred, padded with d + 150) by cv2's
  bilinear resize (source = (dest + 0.5) * scale - 0.5, edges replicated);
- grey = (clip((depth - d) / 150, -1, 1) + 1) / 2 * 255, stored as 8 bits.

Inverting it needs c for each crop:

1. Frame 0 has its raw frame. Its c is found by cropping the raw frame as above for every
   candidate box and centre depth and keeping the one that reproduces crop 0 (mean absolute grey
   difference reported).
2. That c is expressed in a palm frame made from the labelled joints (origin the palm point,
   y from the wrist sides' midpoint to the palm point, x towards the radial wrist side). The
   same offset places a first guess of c on the other frames.
3. Each guess is then fitted, by a translation search, so that the labelled joints land on the
   rebuilt hand and lie behind its surface by the depth that frame 0 shows with its known c. The
   same fit is run on frame 0 from its crop alone: its distance to the c of step 1 says how well
   the fit holds.

Rebuilding maps each raw pixel of the box into the crop and reads the grey bilinearly from the
crop pixels that are on the hand (grey strictly between 0 and 255: 255 is the background at or
beyond d + 150, 0 no reading); every pixel outside the box, or on no hand pixel, has no reading
(0). So the rebuilt frames hold the 300 mm cube around the hand and nothing else, quantised to
300/255 = 1.18 mm steps.

Writes, next to this script: depth_1_*.png (NYU's RGB8 encoding, depth mm = G << 8 | B),
labels_uvd.txt (the 14 evaluated joints, uvd, one line per frame, in the order of frames.txt),
frames.txt, and fit.json (every centre and fit figure). Needs numpy and Pillow (in .venv after
scripts/setup-torch.sh):

    .venv/bin/python data/nyu/real/rebuild.py
"""

import json
import math
import os
import sys

import numpy as np
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
NYU = os.path.join(HERE, "..")
FX, FY = 588.03, 587.07
CUBE = 300.0
HALF = CUBE / 2.0
SIZE = 128
# Test frames (0-based) of the five crops; frame 0 also has its raw frame.
CROPS = [0, 772, 1150, 1350, 1739]
# Indices in the 14 evaluated joints.
WRIST_ULNAR, WRIST_RADIAL, PALM = 11, 12, 13


def read_nyu_png(path):
    rgb = np.asarray(Image.open(path).convert("RGB")).astype(np.int32)
    return ((rgb[:, :, 1] << 8) | rgb[:, :, 2]).astype(np.float64)


def write_nyu_png(path, depth_mm):
    d = np.clip(np.rint(depth_mm), 0, 65535).astype(np.uint16)
    rgb = np.zeros(d.shape + (3,), np.uint8)
    rgb[:, :, 1] = (d >> 8).astype(np.uint8)
    rgb[:, :, 2] = (d & 0xFF).astype(np.uint8)
    tmp = path + ".tmp"
    Image.fromarray(rgb).save(tmp, format="PNG")
    os.replace(tmp, path)


def read_crop(i):
    g = np.asarray(Image.open(os.path.join(NYU, "samples", f"crop128_{i}.png")).convert("L"))
    return g.astype(np.float64)


def labels(i):
    with open(os.path.join(NYU, "nyu_test_groundtruth_label.txt")) as f:
        for k, line in enumerate(f):
            if k == i:
                return np.array([float(x) for x in line.split()]).reshape(14, 3)
    raise SystemExit(f"ground truth has no line {i + 1}")


def frame_name(i):
    with open(os.path.join(NYU, "nyu_test_list.txt")) as f:
        for k, line in enumerate(f):
            if k == i:
                return os.path.basename(line.strip())
    raise SystemExit(f"test list has no line {i + 1}")


def uvd_to_xyz(p):
    # v down here (the sign of fy does not change distances).
    return np.stack([(p[..., 0] - 320.0) * p[..., 2] / FX, (p[..., 1] - 240.0) * p[..., 2] / FY, p[..., 2]], -1)


def xyz_to_uvd(q):
    return np.array([q[0] * FX / q[2] + 320.0, q[1] * FY / q[2] + 240.0, q[2]])


def crop_box(c):
    u, v, d = c
    x0 = int(math.floor((u * d / FX - HALF) / d * FX))
    x1 = int(math.floor((u * d / FX + HALF) / d * FX))
    y0 = int(math.floor((v * d / FY - HALF) / d * FY))
    y1 = int(math.floor((v * d / FY + HALF) / d * FY))
    return x0, x1, y0, y1


def resized_shape(wb, hb):
    """(height, width) of the resized box and its offset (row, col) in the 128x128 crop."""
    if wb > hb:
        w, h = SIZE, int(hb * SIZE / wb)
    else:
        w, h = int(wb * SIZE / hb), SIZE
    return (h, w), (int(math.floor(SIZE / 2 - h / 2)), int(math.floor(SIZE / 2 - w / 2)))


def bilinear_resize(img, h, w):
    """cv2.resize(img, (w, h)) with INTER_LINEAR on a float image."""
    H, W = img.shape

    def axis(n_out, n_in):
        s = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
        s = np.clip(s, 0, None)
        i0 = np.minimum(np.floor(s).astype(int), n_in - 1)
        i1 = np.minimum(i0 + 1, n_in - 1)
        return i0, i1, s - i0

    r0, r1, fr = axis(h, H)
    c0, c1, fc = axis(w, W)
    top = img[r0][:, c0] * (1 - fc) + img[r0][:, c1] * fc
    bot = img[r1][:, c0] * (1 - fc) + img[r1][:, c1] * fc
    return top * (1 - fr[:, None]) + bot * fr[:, None]


def deepmodel_crop(depth, c):
    """The grey crop DeepModel makes of `depth` around c (uvd), before 8-bit rounding."""
    x0, x1, y0, y1 = crop_box(c)
    d = c[2]
    H, W = depth.shape
    box = np.zeros((y1 - y0, x1 - x0))
    ys, xs = slice(max(y0, 0), min(y1, H)), slice(max(x0, 0), min(x1, W))
    box[ys.start - y0 : ys.stop - y0, xs.start - x0 : xs.stop - x0] = depth[ys, xs]
    near, far = d - HALF, d + HALF
    box[(box < near) & (box != 0)] = near
    box[(box > far) & (box != 0)] = far
    (h, w), (r, q) = resized_shape(x1 - x0, y1 - y0)
    out = np.full((SIZE, SIZE), far)
    out[r : r + h, q : q + w] = bilinear_resize(box, h, w)
    return (np.clip((out - d) / HALF, -1, 1) + 1) / 2 * 255


def find_raw_centre(raw, crop, guess):
    """The centre (uvd) whose DeepModel crop of `raw` best reproduces `crop`: the box position
    (whole pixels; u and v enter the crop only through the floor of the box edges) and the
    centre depth, searched in turn until neither moves."""

    def cost(c):
        return np.abs(np.rint(deepmodel_crop(raw, c)) - crop).mean()

    u, v, d = math.floor(guess[0]) + 0.5, math.floor(guess[1]) + 0.5, float(guess[2])
    best = cost((u, v, d))
    reach = 20
    for _ in range(6):
        start = (u, v, d)
        uv = [(u + du, v + dv) for du in range(-reach, reach + 1) for dv in range(-reach, reach + 1)]
        errors = [cost((a, b, d)) for a, b in uv]
        k = int(np.argmin(errors))
        if errors[k] < best:
            best, (u, v) = errors[k], uv[k]
        depths = d + np.arange(-40.0, 40.01, 0.5)
        errors = [cost((u, v, z)) for z in depths]
        k = int(np.argmin(errors))
        if errors[k] < best:
            best, d = errors[k], float(depths[k])
        if (u, v, d) == start:
            break
        reach = 3
    depths = d + np.arange(-0.5, 0.51, 0.05)
    errors = [cost((u, v, z)) for z in depths]
    k = int(np.argmin(errors))
    if errors[k] < best:
        best, d = errors[k], float(depths[k])
    return (u, v, d), best


def palm_frame(j_xyz):
    """Rotation (columns x, y, z) of the palm frame of 14 labelled joints (camera mm)."""
    mid = (j_xyz[WRIST_ULNAR] + j_xyz[WRIST_RADIAL]) / 2
    y = j_xyz[PALM] - mid
    y /= np.linalg.norm(y)
    x = j_xyz[WRIST_RADIAL] - j_xyz[WRIST_ULNAR]
    x -= x.dot(y) * y
    x /= np.linalg.norm(x)
    return np.stack([x, y, np.cross(x, y)], 1)


def crop_coords(c, u, v):
    """Where raw pixel (u, v) lies in the crop of centre c (fractional column, row)."""
    x0, x1, y0, y1 = crop_box(c)
    (h, w), (r, q) = resized_shape(x1 - x0, y1 - y0)
    col = q + (u - x0 + 0.5) * (w / (x1 - x0)) - 0.5
    row = r + (v - y0 + 0.5) * (h / (y1 - y0)) - 0.5
    return col, row


def sample_crop(crop, col, row):
    """Grey at fractional crop positions, from hand pixels only; NaN where there are none."""
    col, row = np.asarray(col, float), np.asarray(row, float)
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    fc, fr = col - c0, row - r0
    num = np.zeros(col.shape)
    den = np.zeros(col.shape)
    for dr, dc, wgt in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        rr, cc = r0 + dr, c0 + dc
        inside = (rr >= 0) & (rr < SIZE) & (cc >= 0) & (cc < SIZE)
        g = np.where(inside, crop[np.clip(rr, 0, SIZE - 1), np.clip(cc, 0, SIZE - 1)], 255.0)
        hand = inside & (g > 0) & (g < 255)
        num += np.where(hand, wgt * g, 0.0)
        den += np.where(hand, wgt, 0.0)
    # A pixel belongs to the hand where the nearest crop pixel does.
    rn, cn = np.rint(row).astype(int), np.rint(col).astype(int)
    inside = (rn >= 0) & (rn < SIZE) & (cn >= 0) & (cn < SIZE)
    gn = np.where(inside, crop[np.clip(rn, 0, SIZE - 1), np.clip(cn, 0, SIZE - 1)], 255.0)
    on_hand = inside & (gn > 0) & (gn < 255) & (den > 0)
    return np.where(on_hand, num / np.maximum(den, 1e-12), np.nan)


def grey_to_depth(g, d):
    return d + (g / 127.5 - 1.0) * HALF


def rebuild(crop, c):
    """The 640x480 depth frame (mm, 0 = no reading) that crop `crop` of centre c came from."""
    x0, x1, y0, y1 = crop_box(c)
    out = np.zeros((480, 640))
    us, vs = np.arange(max(x0, 0), min(x1, 640)), np.arange(max(y0, 0), min(y1, 480))
    uu, vv = np.meshgrid(us, vs)
    col, row = crop_coords(c, uu, vv)
    g = sample_crop(crop, col, row)
    depth = np.where(np.isnan(g), 0.0, grey_to_depth(np.nan_to_num(g), c[2]))
    out[vs[0] : vs[-1] + 1, us[0] : us[-1] + 1] = depth
    return out


def joint_residuals(crop, c, joints_uvd):
    """Per joint: labelled depth minus the rebuilt surface at its pixel (NaN: off the hand)."""
    col, row = crop_coords(c, np.rint(joints_uvd[:, 0]), np.rint(joints_uvd[:, 1]))
    g = sample_crop(crop, col, row)
    return joints_uvd[:, 2] - grey_to_depth(g, c[2])


# The fit's terms: a joint off the rebuilt hand costs OFF_HAND; a joint in front of the surface
# costs its distance in front (beyond IN_FRONT_MM, the sensor's noise); moving the guess costs
# MOVE per mm, so that a guess that already puts the joints on and behind the hand stays.
OFF_HAND, IN_FRONT_MM, MOVE = 5.0, 2.0, 1.0


def fit_cost(res, moved_mm):
    off = np.isnan(res)
    in_front = np.maximum(0.0, -np.nan_to_num(res) - IN_FRONT_MM)
    return OFF_HAND * off.sum() + in_front[~off].sum() + MOVE * moved_mm


def fit_centre(crop, guess_xyz, joints_uvd):
    """The centre (camera mm) nearest the guess that puts the labelled joints on the rebuilt
    hand and behind its surface: a grid search over translations (coarse, then finer)."""

    def cost(q):
        res = joint_residuals(crop, xyz_to_uvd(q), joints_uvd)
        return fit_cost(res, np.linalg.norm(q - guess_xyz))

    best = (cost(guess_xyz), guess_xyz)
    for step, reach in ((4.0, 24.0), (1.0, 4.0), (0.25, 1.0)):
        centre = best[1]
        grid = np.arange(-reach, reach + step / 2, step)
        for dx in grid:
            for dy in grid:
                for dz in grid:
                    q = centre + np.array([dx, dy, dz])
                    e = cost(q)
                    if e < best[0] - 1e-9:
                        best = (e, q)
    return best[1], best[0]


def main():
    raw = read_nyu_png(os.path.join(NYU, "samples", "depth_1_0000001.png"))
    crop0 = read_crop(0)
    j0 = labels(0)
    j0_xyz = uvd_to_xyz(j0)
    # A first guess for joint 34: the palm point (the crop's centre lies near it).
    c0, grey_err = find_raw_centre(raw, crop0, j0[PALM])
    c0_xyz = uvd_to_xyz(np.array(c0))
    r0 = palm_frame(j0_xyz)
    offset = r0.T @ (c0_xyz - j0_xyz[PALM])
    res0 = joint_residuals(crop0, c0, j0)
    rebuilt0 = rebuild(crop0, c0)
    both = (rebuilt0 > 0) & (raw > 0) & (np.abs(raw - c0[2]) < HALF)
    agree = float(np.median(np.abs(rebuilt0[both] - raw[both])))
    report = {
        "camera": {"fx": FX, "fy": FY, "cube_mm": CUBE, "size": SIZE},
        "frame0": {
            "centre_uvd": list(c0),
            "crop_grey_error": grey_err,
            "offset_in_palm_frame_mm": offset.tolist(),
            "offset_from_palm_mm": float(np.linalg.norm(c0_xyz - j0_xyz[PALM])),
            "joints_behind_surface_mm": [None if np.isnan(r) else round(float(r), 2) for r in res0],
            "rebuilt_vs_raw_median_mm": agree,
        },
        "frames": [],
    }
    names, lines = [frame_name(0)], [j0]
    write_nyu_png(os.path.join(HERE, frame_name(0)), raw)
    report["frames"].append({"frame": frame_name(0), "test_index": 0, "source": "raw frame"})
    for i in CROPS:
        crop = read_crop(i)
        j = labels(i)
        jx = uvd_to_xyz(j)
        guess = jx[PALM] + palm_frame(jx) @ offset
        fitted, cost = fit_centre(crop, guess, j)
        entry = {
            "test_index": i,
            "source": f"crop128_{i}.png",
            "guess_uvd": xyz_to_uvd(guess).tolist(),
            "fitted_uvd": xyz_to_uvd(fitted).tolist(),
            "fit_moved_guess_mm": float(np.linalg.norm(fitted - guess)),
            "fit_cost": float(cost),
        }
        if i == 0:
            # How well the fit holds: frame 0 fitted from its crop alone, against the centre
            # that reproduces the crop from the raw frame (which is the one used).
            entry["fit_vs_raw_centre_mm"] = float(np.linalg.norm(fitted - c0_xyz))
            entry["guess_vs_raw_centre_mm"] = float(np.linalg.norm(guess - c0_xyz))
            c = np.array(c0)
        else:
            c = xyz_to_uvd(fitted)
        res = joint_residuals(crop, c, j)
        entry["centre_uvd"] = c.tolist()
        entry["joints_on_hand"] = int((~np.isnan(res)).sum())
        entry["joints_behind_surface_mm"] = [None if np.isnan(r) else round(float(r), 2) for r in res]
        name = "rebuilt_" + frame_name(i)
        entry["frame"] = name
        write_nyu_png(os.path.join(HERE, name), rebuild(crop, c))
        report["frames"].append(entry)
        names.append(name)
        lines.append(j)
    with open(os.path.join(HERE, "frames.txt.tmp"), "w") as f:
        f.write("".join(n + "\n" for n in names))
    os.replace(os.path.join(HERE, "frames.txt.tmp"), os.path.join(HERE, "frames.txt"))
    with open(os.path.join(HERE, "labels_uvd.txt.tmp"), "w") as f:
        for j in lines:
            f.write(" ".join(f"{x:.3f}" for x in j.reshape(-1)) + "\n")
    os.replace(os.path.join(HERE, "labels_uvd.txt.tmp"), os.path.join(HERE, "labels_uvd.txt"))
    with open(os.path.join(HERE, "fit.json.tmp"), "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    os.replace(os.path.join(HERE, "fit.json.tmp"), os.path.join(HERE, "fit.json"))
    json.dump(report, sys.stdout, indent=2)
    print()


if __name__ == "__main__":
    main()
