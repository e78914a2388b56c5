"""A synthetic ShapeNet-like dataset in the exact 3D-R2N2 layout (`python -m lego data synth`).

Each of the 13 R2N2 categories is a parametric generator of convex parts (boxes, prisms,
frusta, hulls: swept wings, tilted backrests, angled lamp arms, wheels, hulls) whose
proportions, part counts, optional parts and colours vary from object to object. Objects are
built in ShapeNet's canonical frame as ShapeNetVox32 stores it (y up, front towards +x, z
across; the real chair and airplane fixtures stand this way) and normalised like ShapeNet
(bounding box centred, diagonal 1). Each object gives

    ShapeNetRendering/<taxonomy_id>/<model_id>/rendering/00.png ... 23.png   137x137 RGBA
    ShapeNetRendering/<taxonomy_id>/<model_id>/rendering/rendering_metadata.txt, renderings.txt
    ShapeNetVox32/<taxonomy_id>/<model_id>/model.binvox                       32^3

and the root gets a Pix2Vox-style ShapeNet.json (written last) plus lego_synth.json (the
generation parameters, so that an identical request is recognised as already done).

Deterministic: every object's random stream is derived from (seed, taxonomy id, index) only,
so the dataset is byte-identical for a seed whatever the number of worker processes.
"""

from __future__ import annotations

import colorsys
import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego import atomic
from lego.data import camera, render, taxonomy
from lego.data.binvox import encode_binvox
from lego.data.render import Part, box, cylinder, hull, rotation
from lego.errors import UsageError

# objects per category of each dataset preset
PRESETS = {
    "tiny": 3,  # tests and notebook CI: seconds
    "small": 160,  # CPU sweeps: 2,080 objects (1,456 train / 208 val / 416 test)
}
SPLIT_FRACTIONS = (0.7, 0.1, 0.2)  # train / val / test, per category
FORMAT_VERSION = 1  # bump when the generators change, so old folders are not taken as current

# Pix2Vox's taxonomy names (it says "aeroplane") and 3D-R2N2's per-category IoU baselines.
# 1- and 5-view values are 3D-R2N2's published ones; 2-4 views are only known to us for
# airplane and chair (the real fixture's ShapeNet.json) and are interpolated for the others.
_PIX2VOX_NAMES = {"airplane": "aeroplane"}
_BASELINE_1_5 = {
    "airplane": (0.513, 0.561), "bench": (0.421, 0.527), "cabinet": (0.716, 0.772),
    "car": (0.798, 0.836), "chair": (0.466, 0.550), "display": (0.468, 0.565),
    "lamp": (0.381, 0.421), "speaker": (0.662, 0.717), "rifle": (0.544, 0.600),
    "sofa": (0.628, 0.706), "table": (0.513, 0.580), "telephone": (0.661, 0.754),
    "watercraft": (0.513, 0.610),
}
_BASELINE_KNOWN = {
    "airplane": (0.513, 0.536, 0.549, 0.556, 0.561),
    "chair": (0.466, 0.515, 0.533, 0.541, 0.55),
}


def baseline(name: str) -> dict[str, float]:
    if name in _BASELINE_KNOWN:
        values = _BASELINE_KNOWN[name]
    else:
        a, b = _BASELINE_1_5[name]
        values = tuple(round(a + (b - a) * i / 4, 3) for i in range(5))
    return {f"{i + 1}-view": v for i, v in enumerate(values)}


# ------------------------------------------------------------------ colours


class Palette:
    """A few related colours per object: main, second (same hue family) and accent."""

    def __init__(self, rng: np.random.Generator):
        h = rng.uniform(0, 1)
        s = rng.uniform(0.15, 0.85)
        v = rng.uniform(0.45, 0.95)
        self.main = np.array(colorsys.hsv_to_rgb(h, s, v))
        self.second = np.array(colorsys.hsv_to_rgb((h + rng.uniform(-0.08, 0.08)) % 1,
                                                   s * rng.uniform(0.4, 1.0), v * rng.uniform(0.55, 0.9)))
        self.accent = np.array(colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.0, 0.6),
                                                   rng.uniform(0.15, 0.9)))


def U(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def chance(rng, p):
    return bool(rng.uniform() < p)


def draw_size(rng, ranges) -> tuple[float, ...]:
    """One uniform draw per (lo, hi) range, in order: e.g. the (height, width, depth) of a box."""
    return tuple(U(rng, lo, hi) for lo, hi in ranges)


# ------------------------------------------------------------------ generators
# Frame while building: x front, y up, z across; any units (normalised afterwards).


def _legs_four(rng, x_half, z_half, top_y, thick, col, round_=False, splay=0.0) -> list[Part]:
    parts = []
    for sx in (-1, 1):
        for sz in (-1, 1):
            top = np.array([sx * x_half, top_y, sz * z_half])
            foot = np.array([sx * x_half * (1 + splay), 0.0, sz * z_half * (1 + splay)])
            if round_ or splay:
                parts.append(cylinder(foot, top, thick / 2, col, sides=10))
            else:
                parts.append(box((top + foot) / 2, (thick, top_y, thick), col))
    return parts


def gen_chair(rng, pal: Palette) -> list[Part]:
    w, d = U(rng, 0.40, 0.60), U(rng, 0.38, 0.58)
    seat_y, seat_t = U(rng, 0.36, 0.50), U(rng, 0.025, 0.09)
    parts = [box((0, seat_y - seat_t / 2, 0), (d, seat_t, w), pal.main)]
    legs = rng.choice(["four", "four", "splay", "pedestal", "sled"])
    lt = U(rng, 0.025, 0.06)
    below = seat_y - seat_t
    if legs in ("four", "splay"):
        parts += _legs_four(rng, d / 2 - lt, w / 2 - lt, below, lt, pal.second,
                            round_=chance(rng, 0.4), splay=U(rng, 0.05, 0.2) if legs == "splay" else 0.0)
        if chance(rng, 0.3):  # stretchers between the legs
            y = U(rng, 0.1, 0.2)
            for sz in (-1, 1):
                parts.append(box((0, y, sz * (w / 2 - lt)), (d - 2 * lt, lt * 0.7, lt * 0.7), pal.second))
    elif legs == "pedestal":
        parts.append(cylinder((0, 0.06, 0), (0, below, 0), U(rng, 0.02, 0.04), pal.second, sides=12))
        n_arms = int(rng.integers(4, 6))
        reach = U(rng, 0.22, 0.32)
        for k in range(n_arms):
            a = 360.0 * k / n_arms + U(rng, 0, 10)
            parts.append(box(rotation("y", a) @ np.array([reach / 2, 0.03, 0]), (reach, 0.04, 0.05),
                             pal.accent, rot=rotation("y", a)))
    else:  # sled: a closed side frame on each side
        for sz in (-1, 1):
            z = sz * (w / 2 - lt)
            parts.append(box((0, lt / 2, z), (d, lt, lt), pal.second))
            parts.append(box((d / 2 - lt, below / 2, z), (lt, below, lt), pal.second))
            parts.append(box((-d / 2 + lt, below / 2, z), (lt, below, lt), pal.second))
    # backrest: tilted backwards about its bottom edge at the seat's rear
    bh, bt, tilt = U(rng, 0.28, 0.62), U(rng, 0.025, 0.08), U(rng, 0, 22)
    bw = w * U(rng, 0.8, 1.0)
    pivot = np.array([-d / 2 + bt / 2, seat_y, 0])
    R = rotation("z", tilt)
    style = rng.choice(["panel", "panel", "slats", "frame"])
    if style == "panel":
        parts.append(box(pivot + R @ np.array([0, bh / 2, 0]), (bt, bh, bw), pal.main, rot=R))
    else:
        post = bt
        for sz in (-1, 1):
            parts.append(box(pivot + R @ np.array([0, bh / 2, sz * (bw / 2 - post / 2)]), (bt, bh, post),
                             pal.main, rot=R))
        top_h = U(rng, 0.05, 0.15) * bh if style == "slats" else U(rng, 0.3, 0.6) * bh
        parts.append(box(pivot + R @ np.array([0, bh - top_h / 2, 0]), (bt, top_h, bw), pal.main, rot=R))
        if style == "slats":
            n = int(rng.integers(2, 6))
            for k in range(n):
                z = -bw / 2 + post + (k + 0.5) * (bw - 2 * post) / n
                parts.append(box(pivot + R @ np.array([0, bh / 2, z]), (bt * 0.7, bh, post * 0.7), pal.second, rot=R))
    if chance(rng, 0.35):  # armrests on posts
        ah, at = U(rng, 0.16, 0.26), U(rng, 0.03, 0.06)
        for sz in (-1, 1):
            z = sz * (w / 2 - at / 2)
            parts.append(box((0, seat_y + ah, z), (d * 0.9, at, at * 1.3), pal.second))
            parts.append(box((d * 0.35, seat_y + ah / 2, z), (at, ah, at), pal.second))
    return parts


def gen_table(rng, pal: Palette) -> list[Part]:
    h, tt = U(rng, 0.42, 0.80), U(rng, 0.02, 0.07)
    a, b = U(rng, 0.6, 1.8), U(rng, 0.5, 1.0)
    lx, lz = (a, b) if chance(rng, 0.5) else (b, a)
    round_top = chance(rng, 0.3)
    if round_top:
        r = min(lx, lz) / 2
        lx = lz = 2 * r
        parts = [cylinder((0, h - tt, 0), (0, h, 0), r, pal.main, sides=24)]
    else:
        parts = [box((0, h - tt / 2, 0), (lx, tt, lz), pal.main)]
    style = rng.choice(["four", "four", "pedestal", "trestle", "panels"])
    lt = U(rng, 0.03, 0.08)
    inset = U(rng, 0.0, 0.12)
    if round_top and style == "four":
        inset = max(inset, 0.15 * lx)
    if style == "four":
        parts += _legs_four(rng, lx / 2 - lt - inset * lx / 2, lz / 2 - lt - inset * lz / 2, h - tt, lt,
                            pal.second, round_=chance(rng, 0.4), splay=U(rng, 0, 0.12) if chance(rng, 0.3) else 0)
        if chance(rng, 0.3):  # apron under the top
            ah = U(rng, 0.04, 0.1)
            parts.append(box((0, h - tt - ah / 2, 0), (lx * (1 - inset) - lt, ah, lz * (1 - inset) - lt), pal.second))
    elif style == "pedestal":
        parts.append(cylinder((0, 0.03, 0), (0, h - tt, 0), U(rng, 0.04, 0.1), pal.second, sides=12))
        if chance(rng, 0.5):
            parts.append(cylinder((0, 0, 0), (0, 0.03, 0), min(lx, lz) * U(rng, 0.25, 0.4), pal.second, sides=20))
        else:
            for ang in (0, 90):
                parts.append(box((0, 0.02, 0), (min(lx, lz) * 0.7, 0.04, lt), pal.second, rot=rotation("y", ang)))
    elif style == "trestle":
        along_x = lx >= lz
        for s in (-1, 1):
            c = (s * (lx / 2 - 0.1 * lx), (h - tt) / 2, 0) if along_x else (0, (h - tt) / 2, s * (lz / 2 - 0.1 * lz))
            size = (lt, h - tt, lz * 0.7) if along_x else (lx * 0.7, h - tt, lt)
            parts.append(box(c, size, pal.second))
        parts.append(box((0, (h - tt) * 0.3, 0), (lx * 0.8, lt, lt) if along_x else (lt, lt, lz * 0.8), pal.second))
    else:  # panels: solid side panels like a desk
        for s in (-1, 1):
            parts.append(box((0, (h - tt) / 2, s * (lz / 2 - lt / 2)), (lx * U(rng, 0.8, 1.0), h - tt, lt), pal.second))
    if chance(rng, 0.25) and style in ("four", "panels"):  # lower shelf
        parts.append(box((0, h * U(rng, 0.15, 0.3), 0), (lx * 0.8, tt, lz * 0.8), pal.main))
    return parts


def gen_bench(rng, pal: Palette) -> list[Part]:
    L, d = U(rng, 1.0, 2.2), U(rng, 0.3, 0.55)
    sy, st = U(rng, 0.36, 0.5), U(rng, 0.03, 0.08)
    parts = []
    if chance(rng, 0.5):  # slatted seat
        n = int(rng.integers(3, 6))
        gap = d * U(rng, 0.03, 0.08)
        sw = (d - gap * (n - 1)) / n
        for k in range(n):
            parts.append(box((-d / 2 + sw / 2 + k * (sw + gap), sy - st / 2, 0), (sw, st, L), pal.main))
    else:
        parts.append(box((0, sy - st / 2, 0), (d, st, L), pal.main))
    style = rng.choice(["four", "slabs", "six"])
    lt = U(rng, 0.04, 0.08)
    if style == "slabs":
        for s in (-1, 1):
            parts.append(box((0, (sy - st) / 2, s * (L / 2 - lt)), (d * U(rng, 0.8, 1), sy - st, lt), pal.second))
    else:
        parts += _legs_four(rng, d / 2 - lt, L / 2 - lt, sy - st, lt, pal.second, round_=chance(rng, 0.3))
        if style == "six":
            for sx in (-1, 1):
                parts.append(box((sx * (d / 2 - lt), (sy - st) / 2, 0), (lt, sy - st, lt), pal.second))
    if chance(rng, 0.6):  # backrest
        bh, tilt = U(rng, 0.25, 0.5), U(rng, 0, 18)
        R = rotation("z", tilt)
        pivot = np.array([-d / 2 + 0.02, sy, 0])
        if chance(rng, 0.5):
            parts.append(box(pivot + R @ np.array([0, bh / 2, 0]), (0.04, bh, L), pal.main, rot=R))
        else:
            n = int(rng.integers(2, 4))
            for k in range(n):
                y = bh * (k + 0.7) / (n + 0.2)
                parts.append(box(pivot + R @ np.array([0, y, 0]), (0.03, bh / (n * 2), L), pal.main, rot=R))
            for s in (-1, 1):
                parts.append(box(pivot + R @ np.array([0, bh / 2, s * (L / 2 - lt)]), (0.04, bh, lt), pal.second, rot=R))
    if chance(rng, 0.3):  # armrests
        ah = U(rng, 0.15, 0.25)
        for s in (-1, 1):
            parts.append(box((0, sy + ah, s * (L / 2 - 0.03)), (d, 0.04, 0.06), pal.second))
            parts.append(box((d / 3, sy + ah / 2, s * (L / 2 - 0.03)), (0.04, ah, 0.04), pal.second))
    return parts


def gen_sofa(rng, pal: Palette) -> list[Part]:
    L, d = U(rng, 1.3, 2.5), U(rng, 0.7, 1.0)
    leg_h = U(rng, 0.0, 0.12) if chance(rng, 0.6) else 0.0
    base_h = U(rng, 0.15, 0.3)
    arm_w = U(rng, 0.08, 0.25) if chance(rng, 0.85) else 0.0
    back_t = U(rng, 0.12, 0.25)
    parts = [box((0, leg_h + base_h / 2, 0), (d, base_h, L), pal.main)]
    inner = L - 2 * arm_w
    n_cush = int(rng.integers(1, 4))
    ch = U(rng, 0.08, 0.16)
    cw = inner / n_cush
    for k in range(n_cush):
        parts.append(box((back_t / 2, leg_h + base_h + ch / 2, -inner / 2 + (k + 0.5) * cw),
                         (d - back_t, ch, cw * 0.97), pal.second))
    bh = U(rng, 0.3, 0.55)
    tilt = U(rng, 0, 12)
    R = rotation("z", tilt)
    pivot = np.array([-d / 2 + back_t / 2, leg_h + base_h, 0])
    parts.append(box(pivot + R @ np.array([0, bh / 2, 0]), (back_t, bh, L), pal.main, rot=R))
    if arm_w:
        ah = U(rng, 0.1, 0.3)
        for s in (-1, 1):
            parts.append(box((0, leg_h + (base_h + ah) / 2, s * (L / 2 - arm_w / 2)), (d, base_h + ah, arm_w), pal.main))
    if chance(rng, 0.25):  # chaise: an L-shaped extension on one side
        s = 1 if chance(rng, 0.5) else -1
        ext = U(rng, 0.5, 0.8)
        cwid = U(rng, 0.6, 0.9)
        parts.append(box((d / 2 + ext / 2, leg_h + base_h / 2, s * (L / 2 - cwid / 2)), (ext, base_h, cwid), pal.main))
    if leg_h:
        parts += _legs_four(rng, d / 2 - 0.05, L / 2 - 0.05, leg_h, 0.04, pal.accent, round_=True)
    return parts


# (height, width, depth) ranges of each kind, in the order the kind is drawn
CABINET_SIZES = {"wardrobe": ((1.5, 2.1), (0.8, 1.4), (0.45, 0.65)), "dresser": ((0.7, 1.2), (0.8, 1.6), (0.4, 0.6)),
                 "nightstand": ((0.45, 0.7), (0.4, 0.6), (0.35, 0.5)), "low": ((0.4, 0.6), (1.2, 2.0), (0.35, 0.5))}


def gen_cabinet(rng, pal: Palette) -> list[Part]:
    kind = rng.choice(list(CABINET_SIZES))
    h, w, d = draw_size(rng, CABINET_SIZES[kind])
    foot = U(rng, 0.05, 0.15) if chance(rng, 0.5) else 0.0
    parts = [box((0, foot + h / 2, 0), (d, h, w), pal.main)]
    if foot:
        if chance(rng, 0.5):
            parts += _legs_four(rng, d / 2 - 0.04, w / 2 - 0.04, foot, 0.05, pal.second, round_=chance(rng, 0.5))
        else:
            parts.append(box((0, foot / 2, 0), (d * 0.92, foot, w * 0.95), pal.second))
    if chance(rng, 0.4):  # top slab overhang
        parts.append(box((0.01, foot + h + 0.015, 0), (d + 0.04, 0.03, w + 0.04), pal.second))
    rows = int(rng.integers(1, 5)) if kind != "wardrobe" else int(rng.integers(1, 3))
    cols = int(rng.integers(1, 4))
    margin = 0.03
    ph, pw = (h - margin * (rows + 1)) / rows, (w - margin * (cols + 1)) / cols
    pt = U(rng, 0.01, 0.025)
    for r in range(rows):
        for c in range(cols):
            y = foot + margin + ph / 2 + r * (ph + margin)
            z = -w / 2 + margin + pw / 2 + c * (pw + margin)
            parts.append(box((d / 2 + pt / 2, y, z), (pt, ph, pw), pal.second))
            if chance(rng, 0.8):  # handle
                parts.append(box((d / 2 + pt + 0.012, y + (ph * 0.3 if rows == 1 else 0), z),
                                 (0.025, 0.02 + 0.1 * (rows == 1), min(0.12, pw * 0.4)), pal.accent))
    return parts


def gen_car(rng, pal: Palette) -> list[Part]:
    kind = rng.choice(["sedan", "hatch", "suv", "pickup", "van"])
    L, W = U(rng, 3.6, 5.2), U(rng, 1.6, 2.0)
    clear = U(rng, 0.15, 0.22) if kind in ("sedan", "hatch") else U(rng, 0.22, 0.35)
    bh = U(rng, 0.45, 0.7)
    nose = U(rng, 0.2, 0.6)
    z = W / 2
    body = [(-L / 2, clear, -z), (-L / 2, clear, z), (-L / 2, clear + bh, -z), (-L / 2, clear + bh, z),
            (L / 2, clear, -z), (L / 2, clear, z), (L / 2, clear + bh * U(rng, 0.5, 0.75), -z),
            (L / 2, clear + bh * U(rng, 0.5, 0.75), z),
            (L / 2 - nose, clear + bh, -z), (L / 2 - nose, clear + bh, z)]
    # round off the corners a little: shrink the top outline inwards
    parts = [hull(body, pal.main)]
    top = clear + bh
    ch = U(rng, 0.35, 0.6) * (1.25 if kind == "van" else 1.0)
    if kind == "sedan":
        x0, x1 = -L * U(rng, 0.3, 0.36), L * U(rng, 0.1, 0.22)
    elif kind == "hatch" or kind == "suv":
        x0, x1 = -L / 2 + 0.05, L * U(rng, 0.08, 0.2)
    elif kind == "pickup":
        x0, x1 = -L * U(rng, 0.05, 0.12), L * U(rng, 0.12, 0.22)
    else:
        x0, x1 = -L / 2 + 0.02, L / 2 - nose * 0.6
    rake_f, rake_r = U(rng, 0.2, 0.6) * ch * 1.6, U(rng, 0.05, 0.4) * ch * (0.4 if kind in ("suv", "van") else 1.0)
    cz0, cz1 = z * 0.95, z * U(rng, 0.78, 0.9)
    cabin = [(x0, top, -cz0), (x0, top, cz0), (x1, top, -cz0), (x1, top, cz0),
             (x0 + rake_r, top + ch, -cz1), (x0 + rake_r, top + ch, cz1),
             (x1 - rake_f, top + ch, -cz1), (x1 - rake_f, top + ch, cz1)]
    parts.append(hull(cabin, pal.accent * 0.5 + pal.main * 0.5 if chance(rng, 0.5) else pal.main))
    if kind == "pickup":  # bed walls
        for s in (-1, 1):
            parts.append(box(((x0 - L / 2) / 2, top + 0.12, s * (z - 0.04)), (x0 + L / 2, 0.24, 0.08), pal.main))
        parts.append(box((-L / 2 + 0.04, top + 0.12, 0), (0.08, 0.24, W), pal.main))
    r = U(rng, 0.3, 0.45)
    wt = U(rng, 0.18, 0.28)
    wx = L / 2 - r * U(rng, 1.2, 1.8)
    for sx in (-1, 1):
        for s in (-1, 1):
            zc = s * (z - wt / 2 + 0.03)
            parts.append(cylinder((sx * wx, r, zc - wt / 2), (sx * wx, r, zc + wt / 2), r, pal.accent * 0.3, sides=16))
    if chance(rng, 0.2):  # rear spoiler
        parts.append(box((-L / 2 + 0.15, top + 0.15, 0), (0.25, 0.04, W * 0.9), pal.second))
    return parts


def _wing(root_le, root_chord, tip_chord, span, sweep_deg, dihedral_deg, thick, side, col) -> Part:
    """A tapered swept wing half: root at root_le (x of the leading edge), out to z = side*span."""
    x, y, z = root_le
    dx = span * math.tan(math.radians(sweep_deg))
    dy = span * math.tan(math.radians(dihedral_deg))
    pts = []
    for (px, py, pz, c, t) in ((x, y, z, root_chord, thick), (x - dx, y + dy, z + side * span, tip_chord, thick * 0.5)):
        for xx in (px, px - c):
            for yy in (py - t / 2, py + t / 2):
                pts.append((xx, yy, pz))
    return hull(pts, col)


def gen_airplane(rng, pal: Palette) -> list[Part]:
    L = U(rng, 8, 14)
    r = U(rng, 0.04, 0.075) * L
    xf, xr = L * U(rng, 0.28, 0.36), -L * U(rng, 0.25, 0.32)
    parts = [cylinder((xr, 0, 0), (xf, 0, 0), r, pal.main, sides=14),
             cylinder((xf, 0, 0), (L / 2, -0.2 * r, 0), r, pal.main, r1=r * U(rng, 0.05, 0.35), sides=14),
             cylinder((xr, 0, 0), (-L / 2, r * 0.5, 0), r, pal.main, r1=r * U(rng, 0.15, 0.35), sides=14)]
    span = U(rng, 0.4, 0.65) * L
    cr = U(rng, 0.13, 0.25) * L
    ct = cr * U(rng, 0.2, 0.6)
    sweep = U(rng, 0, 40)
    dih = U(rng, -3, 8)
    wy = rng.choice([-0.6, 0.0, 0.7]) * r
    wx = U(rng, 0.0, 0.18) * L + cr / 2
    wt = U(rng, 0.012, 0.025) * L
    for side in (-1, 1):
        parts.append(_wing((wx, wy, 0), cr, ct, span, sweep, dih, wt, side, pal.second))
    # tail: fin and horizontal stabilisers (optionally a T-tail)
    fh = U(rng, 0.1, 0.2) * L
    fc = U(rng, 0.08, 0.15) * L
    fsweep = U(rng, 20, 50)
    fx = -L / 2 + fc + 0.02 * L
    dxf = fh * math.tan(math.radians(fsweep))
    ft = wt * 0.8
    fin = [(fx, 0, -ft / 2), (fx, 0, ft / 2), (fx - fc, 0, -ft / 2), (fx - fc, 0, ft / 2),
           (fx - dxf, fh, -ft / 4), (fx - dxf, fh, ft / 4), (fx - dxf - fc * 0.5, fh, -ft / 4), (fx - dxf - fc * 0.5, fh, ft / 4)]
    parts.append(hull(fin, pal.main))
    t_tail = chance(rng, 0.25)
    hs_span, hs_c = U(rng, 0.12, 0.22) * L, fc * U(rng, 0.6, 1.0)
    hs_y = fh if t_tail else r * 0.3
    hs_x = (fx - dxf if t_tail else fx) + 0.0
    for side in (-1, 1):
        parts.append(_wing((hs_x, hs_y, 0), hs_c, hs_c * 0.5, hs_span, sweep * 0.8 + 5, 0, wt * 0.7, side, pal.second))
    n_eng = int(rng.choice([0, 2, 2, 4]))
    er = r * U(rng, 0.3, 0.5)
    el = cr * U(rng, 0.5, 0.9)
    for k in range(n_eng // 2):
        zz = span * (0.3 + 0.3 * k)
        xx = wx - zz * math.tan(math.radians(sweep)) + el * 0.3
        for side in (-1, 1):
            parts.append(cylinder((xx, wy - er * 1.2, side * zz), (xx - el, wy - er * 1.2, side * zz), er,
                                  pal.accent, sides=12))
    return parts


def gen_rifle(rng, pal: Palette) -> list[Part]:
    L = U(rng, 0.9, 1.4)
    rl, rh, rw = U(rng, 0.22, 0.35) * L, U(rng, 0.06, 0.1) * L, U(rng, 0.035, 0.05) * L
    rx = U(rng, -0.1, 0.05) * L
    parts = [box((rx, 0, 0), (rl, rh, rw), pal.main)]
    br = U(rng, 0.008, 0.016) * L
    parts.append(cylinder((rx + rl / 2, rh * 0.2, 0), (L / 2, rh * 0.2, 0), br, pal.accent, sides=10))
    if chance(rng, 0.6):  # handguard around the rear of the barrel
        hl = U(rng, 0.15, 0.35) * L
        parts.append(box((rx + rl / 2 + hl / 2, rh * 0.05, 0), (hl, rh * 0.7, rw * 0.9), pal.second))
    # stock: from the receiver's rear down to the butt
    sx0 = rx - rl / 2
    drop = U(rng, 0.0, 0.08) * L
    bh = U(rng, 0.1, 0.16) * L
    stock = [(sx0, rh / 2, -rw / 2), (sx0, rh / 2, rw / 2), (sx0, -rh / 2, -rw / 2), (sx0, -rh / 2, rw / 2),
             (-L / 2, rh / 2 - drop, -rw * 0.6), (-L / 2, rh / 2 - drop, rw * 0.6),
             (-L / 2, rh / 2 - drop - bh, -rw * 0.6), (-L / 2, rh / 2 - drop - bh, rw * 0.6)]
    parts.append(hull(stock, pal.second))
    # pistol grip, slanted back
    gl = U(rng, 0.08, 0.13) * L
    R = rotation("z", U(rng, 10, 30))
    parts.append(box(np.array([sx0 + rl * 0.2, -rh / 2, 0]) + R @ np.array([0, -gl / 2, 0]), (rw * 1.1, gl, rw), pal.second, rot=R))
    if chance(rng, 0.7):  # magazine, slanted forward
        ml = U(rng, 0.1, 0.2) * L
        R = rotation("z", -U(rng, 0, 20))
        parts.append(box(np.array([rx + rl * 0.2, -rh / 2, 0]) + R @ np.array([0, -ml / 2, 0]), (rw * 1.6, ml, rw * 0.8), pal.accent, rot=R))
    if chance(rng, 0.5):  # scope on two mounts
        sl, sr = U(rng, 0.18, 0.3) * L, U(rng, 0.015, 0.03) * L
        sy = rh / 2 + sr + 0.02 * L
        parts.append(cylinder((rx - sl / 2, sy, 0), (rx + sl / 2, sy, 0), sr, pal.accent, sides=12))
        for m in (-1, 1):
            parts.append(box((rx + m * sl * 0.25, rh / 2 + 0.01 * L, 0), (0.02 * L, 0.02 * L + sr, rw * 0.6), pal.accent))
    if chance(rng, 0.2):  # bipod
        for s in (-1, 1):
            parts.append(cylinder((L * 0.25, 0, 0), (L * 0.3, -0.15 * L, s * 0.06 * L), 0.006 * L, pal.accent, sides=8))
    return parts


def gen_lamp(rng, pal: Palette) -> list[Part]:
    kind = rng.choice(["desk", "floor", "table", "arc"])
    parts = []
    base_r = U(rng, 0.08, 0.16)
    base_h = U(rng, 0.02, 0.05)
    if chance(rng, 0.7):
        parts.append(cylinder((0, 0, 0), (0, base_h, 0), base_r, pal.second, sides=20))
    else:
        parts.append(box((0, base_h / 2, 0), (base_r * 1.8, base_h, base_r * 1.8), pal.second))
    arm_r = U(rng, 0.006, 0.015)
    p = np.array([0.0, base_h, 0.0])
    if kind == "desk":  # 2-3 angled arm segments
        n = int(rng.integers(2, 4))
        ang = U(rng, 60, 85)
        for k in range(n):
            seg = U(rng, 0.2, 0.35)
            d = np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang)), 0])
            q = p + seg * d
            parts.append(cylinder(p, q, arm_r, pal.main, sides=8))
            p = q
            ang -= U(rng, 40, 80)
        direction = np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang)), 0])
        direction /= np.linalg.norm(direction)
        sl, sr = U(rng, 0.08, 0.16), U(rng, 0.05, 0.1)
        parts.append(cylinder(p, p + sl * direction, sr * U(rng, 0.2, 0.5), pal.accent, r1=sr, sides=16))
    elif kind in ("floor", "table"):
        hgt = U(rng, 1.2, 1.7) if kind == "floor" else U(rng, 0.25, 0.45)
        body_r = arm_r if kind == "floor" or chance(rng, 0.4) else U(rng, 0.03, 0.08)
        parts.append(cylinder(p, p + (0, hgt, 0), body_r, pal.main, sides=12))
        sr_bot, sh = U(rng, 0.12, 0.25), U(rng, 0.12, 0.3)
        sr_top = sr_bot * U(rng, 0.4, 1.0)
        y0 = base_h + hgt - sh * U(rng, 0.3, 0.7)
        parts.append(cylinder((0, y0, 0), (0, y0 + sh, 0), sr_bot, pal.accent, r1=sr_top, sides=20))
    else:  # arc: a tall bent pole with a hanging shade
        hgt = U(rng, 1.0, 1.6)
        reach = U(rng, 0.4, 0.8)
        pts = [p]
        for k in range(1, 5):
            a = k / 4 * math.pi / 2
            pts.append(np.array([reach * (1 - math.cos(a)), base_h + hgt * math.sin(a) ** 0.7, 0]))
        for a, b in zip(pts[:-1], pts[1:]):
            parts.append(cylinder(a, b, arm_r * 1.5, pal.main, sides=8))
        top = pts[-1]
        sr, sh = U(rng, 0.12, 0.22), U(rng, 0.1, 0.2)
        parts.append(cylinder(top, top - (0, sh, 0), sr * 0.3, pal.accent, r1=sr, sides=20))
    return parts


SPEAKER_SIZES = {"bookshelf": ((0.3, 0.45), (0.18, 0.28), (0.2, 0.3)), "tower": ((0.8, 1.2), (0.2, 0.32), (0.25, 0.4)),
                 "round": ((0.3, 0.45), (0.18, 0.28), (0.2, 0.3)), "sub": None}  # sub: a cube, one draw


def gen_speaker(rng, pal: Palette) -> list[Part]:
    kind = rng.choice(list(SPEAKER_SIZES))
    if kind == "sub":  # a cube
        h = w = d = U(rng, 0.35, 0.5)
    else:
        h, w, d = draw_size(rng, SPEAKER_SIZES[kind])
    foot = U(rng, 0.02, 0.06) if chance(rng, 0.35) else 0.0
    if kind == "round":
        parts = [cylinder((0, foot, 0), (0, foot + h, 0), w / 2, pal.main, sides=20)]
        face = w / 2
    elif chance(rng, 0.2):  # slanted top
        dx = d / 2
        parts = [hull([(-dx, foot, -w / 2), (-dx, foot, w / 2), (dx, foot, -w / 2), (dx, foot, w / 2),
                       (-dx, foot + h * U(rng, 0.7, 0.9), -w / 2), (-dx, foot + h * 0.8, w / 2),
                       (dx, foot + h, -w / 2), (dx, foot + h, w / 2)], pal.main)]
        face = d / 2
    else:
        parts = [box((0, foot + h / 2, 0), (d, h, w), pal.main)]
        face = d / 2
    n = 1 if kind == "sub" else int(rng.integers(1, 4))
    for k in range(n):
        rr = (w * U(rng, 0.3, 0.42)) * (0.5 if k == n - 1 and n > 1 else 1.0)
        y = foot + h * (k + 0.5) / n
        parts.append(cylinder((face - 0.005, y, 0), (face + U(rng, 0.01, 0.03), y, 0), rr, pal.accent, sides=16))
    if foot:
        parts += _legs_four(rng, d / 2 - 0.03, w / 2 - 0.03, foot, 0.03, pal.second, round_=True)
    return parts


def gen_display(rng, pal: Palette) -> list[Part]:
    sw = U(rng, 0.5, 0.95)
    sh = sw * U(rng, 0.5, 0.8)
    st = U(rng, 0.02, 0.06)
    neck_h = U(rng, 0.05, 0.25)
    base_t = U(rng, 0.015, 0.04)
    y0 = base_t + neck_h
    tilt = U(rng, 0, 10)
    R = rotation("z", tilt)
    centre = np.array([0, y0 + sh / 2, 0])
    parts = [box(centre, (st, sh, sw), pal.main, rot=R)]
    # screen face: a slightly inset dark panel on the front (+x)
    parts.append(box(centre + R @ np.array([st / 2, 0, 0]), (0.006, sh * 0.9, sw * 0.94), pal.accent * 0.4, rot=R))
    if chance(rng, 0.15):  # CRT-style back
        back = centre + R @ np.array([-st / 2, 0, 0])
        parts.append(cylinder(back, back + R @ np.array([-sh * U(rng, 0.5, 0.9), 0, 0]), sh * 0.45, pal.main,
                              r1=sh * 0.2, sides=4))
    style = rng.choice(["neck", "neck", "feet", "slab"])
    if style == "neck":
        parts.append(box((-st, base_t + (neck_h + sh * 0.3) / 2, 0), (0.03, neck_h + sh * 0.3, U(rng, 0.04, 0.12)), pal.second))
        bw, bd = sw * U(rng, 0.3, 0.6), U(rng, 0.15, 0.3)
        if chance(rng, 0.5):
            parts.append(box((-st, base_t / 2, 0), (bd, base_t, bw), pal.second))
        else:
            parts.append(cylinder((-st, 0, 0), (-st, base_t, 0), bd * 0.7, pal.second, sides=16))
    elif style == "feet":
        for s in (-1, 1):
            parts.append(box((0, (y0 + 0.02) / 2, s * sw * 0.38), (0.03, y0 + 0.02, 0.03), pal.second))
            parts.append(box((0, base_t / 2, s * sw * 0.38), (U(rng, 0.12, 0.22), base_t, 0.04), pal.second))
    else:
        parts.append(box((-st, y0 / 2 + 0.01, 0), (U(rng, 0.05, 0.12), y0 + 0.02, sw * U(rng, 0.2, 0.5)), pal.second))
    return parts


def gen_telephone(rng, pal: Palette) -> list[Part]:
    kind = rng.choice(["smartphone", "smartphone", "feature", "desk"])
    if kind == "desk":
        w, d, h = U(rng, 0.18, 0.25), U(rng, 0.18, 0.24), U(rng, 0.06, 0.1)
        parts = [hull([(-d / 2, 0, -w / 2), (-d / 2, 0, w / 2), (d / 2, 0, -w / 2), (d / 2, 0, w / 2),
                       (-d / 2, h, -w / 2), (-d / 2, h, w / 2), (d / 2, h * 0.4, -w / 2), (d / 2, h * 0.4, w / 2)], pal.main)]
        parts.append(box((-d * 0.15, h + 0.02, 0), (0.05, 0.04, w * 1.05), pal.second))  # handset
        for s in (-1, 1):
            parts.append(box((-d * 0.15, h + 0.045, s * w * 0.45), (0.06, 0.03, 0.05), pal.second))
        for i in range(3):
            for j in range(3):
                parts.append(box((d * (0.05 + 0.12 * i), h * (0.8 - 0.15 * i) + 0.005, (j - 1) * 0.04), (0.025, 0.01, 0.025), pal.accent))
        return parts
    h = U(rng, 0.11, 0.16)
    w = h * U(rng, 0.4, 0.55)
    t = U(rng, 0.007, 0.014) * (2.0 if kind == "feature" else 1.0)
    lean = rotation("z", U(rng, -8, 8))
    parts = [box((0, h / 2, 0), (t, h, w), pal.main, rot=lean)]
    front = np.array([t / 2, h / 2, 0])
    if kind == "smartphone":
        parts.append(box(lean @ front + lean @ np.array([0.001, 0, 0]), (0.002, h * 0.88, w * 0.9), pal.accent * 0.3, rot=lean))
        if chance(rng, 0.6):  # camera bump on the back
            parts.append(box(lean @ np.array([-t / 2 - 0.001, h * 0.85, w * 0.25]), (0.003, h * 0.12, w * 0.3), pal.second, rot=lean))
    else:
        parts.append(box(lean @ np.array([t / 2 + 0.001, h * 0.72, 0]), (0.002, h * 0.35, w * 0.8), pal.accent * 0.3, rot=lean))
        for i in range(4):
            for j in range(3):
                parts.append(box(lean @ np.array([t / 2 + 0.002, h * (0.42 - 0.09 * i), (j - 1) * w * 0.28]),
                                 (0.004, h * 0.05, w * 0.2), pal.second, rot=lean))
        if chance(rng, 0.5):  # antenna
            parts.append(cylinder(lean @ np.array([0, h, w * 0.3]), lean @ np.array([0, h * 1.25, w * 0.3]), 0.004, pal.accent, sides=8))
    return parts


def gen_watercraft(rng, pal: Palette) -> list[Part]:
    kind = rng.choice(["motorboat", "ship", "sailboat"])
    L = U(rng, 5, 12) if kind != "ship" else U(rng, 20, 60)
    B = L * U(rng, 0.18, 0.35) if kind != "ship" else L * U(rng, 0.12, 0.18)
    D = B * U(rng, 0.35, 0.6)
    bow = L * U(rng, 0.2, 0.35)
    stern = B / 2 * U(rng, 0.7, 1.0)
    deck = [(L / 2, D, 0), (L / 2 - bow, D, -B / 2), (L / 2 - bow, D, B / 2), (-L / 2, D, -stern), (-L / 2, D, stern)]
    keel_w = B * U(rng, 0.05, 0.25)
    keel = [(L / 2 - bow * U(rng, 0.1, 0.5), 0, 0), (-L / 2 + L * 0.05, D * U(rng, 0.0, 0.3), -keel_w),
            (-L / 2 + L * 0.05, D * U(rng, 0.0, 0.3), keel_w), (-L / 2, D * 0.3, -stern * 0.8), (-L / 2, D * 0.3, stern * 0.8)]
    parts = [hull(deck + keel, pal.main)]
    if kind == "sailboat":
        mh = L * U(rng, 0.8, 1.4)
        mx = L * U(rng, 0.0, 0.15)
        parts.append(cylinder((mx, D, 0), (mx, D + mh, 0), L * 0.008, pal.accent, sides=8))
        sail_foot = L * U(rng, 0.3, 0.5)
        ts = L * 0.004
        parts.append(hull([(mx - 0.01 * L, D + mh * 0.1, -ts), (mx - 0.01 * L, D + mh * 0.1, ts),
                           (mx - sail_foot, D + mh * 0.1, -ts), (mx - sail_foot, D + mh * 0.1, ts),
                           (mx - 0.01 * L, D + mh * 0.95, -ts), (mx - 0.01 * L, D + mh * 0.95, ts)], np.full(3, 0.92)))
        if chance(rng, 0.5):  # jib
            parts.append(hull([(mx + 0.01 * L, D + mh * 0.05, -ts), (mx + 0.01 * L, D + mh * 0.05, ts),
                               (L / 2 - bow * 0.2, D + mh * 0.05, 0), (mx + 0.01 * L, D + mh * 0.8, 0)], np.full(3, 0.85)))
        if chance(rng, 0.5):
            parts.append(box((-L * 0.1, D + L * 0.03, 0), (L * 0.25, L * 0.06, B * 0.5), pal.second))
    else:
        n = int(rng.integers(1, 4)) if kind == "ship" else int(rng.integers(1, 3))
        cl, cw, x = L * U(rng, 0.25, 0.45), B * U(rng, 0.5, 0.8), -L * U(rng, 0.0, 0.2)
        y = D
        for k in range(n):
            ch = (L * U(rng, 0.04, 0.07) if kind == "ship" else B * U(rng, 0.25, 0.45))
            if kind == "motorboat" and k == 0:  # raked windscreen cabin
                parts.append(hull([(x - cl / 2, y, -cw / 2), (x - cl / 2, y, cw / 2), (x + cl / 2, y, -cw / 2), (x + cl / 2, y, cw / 2),
                                   (x - cl / 2, y + ch, -cw / 2), (x - cl / 2, y + ch, cw / 2),
                                   (x + cl / 2 - ch * 1.2, y + ch, -cw / 2), (x + cl / 2 - ch * 1.2, y + ch, cw / 2)], pal.second))
            else:
                parts.append(box((x, y + ch / 2, 0), (cl, ch, cw), pal.second))
            y += ch
            cl *= U(rng, 0.5, 0.85)
            cw *= U(rng, 0.7, 0.95)
        if kind == "ship":
            for k in range(int(rng.integers(0, 3))):
                fx = x - L * 0.08 * (k + 1)
                parts.append(cylinder((fx, D, 0), (fx, y + L * 0.06, 0), B * U(rng, 0.08, 0.14), pal.accent, sides=12))
            if chance(rng, 0.6):
                parts.append(cylinder((x + L * 0.05, y, 0), (x + L * 0.05, y + L * 0.12, 0), L * 0.003, pal.accent, sides=6))
    return parts


GENERATORS = {
    "airplane": gen_airplane, "bench": gen_bench, "cabinet": gen_cabinet, "car": gen_car,
    "chair": gen_chair, "display": gen_display, "lamp": gen_lamp, "speaker": gen_speaker,
    "rifle": gen_rifle, "sofa": gen_sofa, "table": gen_table, "telephone": gen_telephone,
    "watercraft": gen_watercraft,
}


# ------------------------------------------------------------------ one object


@dataclass
class SynthObject:
    taxonomy_id: str
    model_id: str
    parts: list  # normalised Parts
    grid: np.ndarray  # (32, 32, 32) bool, indexed [x, y, z]
    translate: tuple  # binvox header: bounding-box minimum (-extent / 2)
    scale: float  # binvox header: side of the grid's cube (largest extent)
    views: list  # 24 camera.View


def _stream(seed: int, taxonomy_id: str, index: int, purpose: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, int(taxonomy_id), int(index), purpose])


def model_id(seed: int, taxonomy_id: str, index: int) -> str:
    """A ShapeNet-looking id (32 hex digits) fixed by (seed, taxonomy id, index)."""
    return hashlib.md5(f"lego-synth:{seed}:{taxonomy_id}:{index}".encode()).hexdigest()


def make_object(taxonomy_id: str, index: int, seed: int = 0, n_views: int = taxonomy.N_RENDERINGS) -> SynthObject:
    """Build object `index` of a category: parts, 32^3 grid, binvox header and cameras."""
    name = taxonomy.CATEGORIES[taxonomy_id]
    rng = _stream(seed, taxonomy_id, index, 0)
    parts = GENERATORS[name](rng, Palette(rng))
    parts, extent = render.normalise(parts)
    scale = float(extent.max())
    grid = render.voxelize(parts, taxonomy.N_VOX, scale)
    views = camera.sample_views(_stream(seed, taxonomy_id, index, 1), n_views)
    translate = tuple(float(-e / 2) for e in extent)
    return SynthObject(taxonomy_id, model_id(seed, taxonomy_id, index), parts, grid, translate, scale, views)


def write_object(root: Path, obj: SynthObject) -> None:
    """Write one object's renderings, metadata and binvox under root, in the R2N2 layout."""
    ids = {"taxonomy_id": obj.taxonomy_id, "model_id": obj.model_id}
    rdir = root / taxonomy.METADATA_TEMPLATE.format(**ids)
    rdir = rdir.parent
    rdir.mkdir(parents=True, exist_ok=True)
    images = render.render(obj.parts, obj.views)  # (24, 137, 137, 4)
    names = []
    for i, img in enumerate(images):
        path = root / taxonomy.RENDERING_TEMPLATE.format(view=i, **ids)
        atomic.write_bytes(path, render.encode_png(img))
        names.append(path.name)
    atomic.write_bytes(root / taxonomy.METADATA_TEMPLATE.format(**ids), camera.format_metadata(obj.views).encode("ascii"))
    atomic.write_bytes(root / taxonomy.RENDERINGS_LIST_TEMPLATE.format(**ids), "".join(n + "\n" for n in names).encode("ascii"))
    vox = root / taxonomy.VOXEL_TEMPLATE.format(**ids)
    vox.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_bytes(vox, encode_binvox(obj.grid, obj.translate, obj.scale))


def _job(args) -> str:
    root, taxonomy_id, index, seed = args
    obj = make_object(taxonomy_id, index, seed)
    write_object(Path(root), obj)
    return obj.model_id


# ------------------------------------------------------------------ the dataset


def splits(n: int, seed: int, taxonomy_id: str) -> dict[str, list[int]]:
    """Object indices of each split (~70/10/20, at least one per split once n >= 3)."""
    order = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(taxonomy_id), 2]).permutation(n)
    n_test = max(1, round(n * SPLIT_FRACTIONS[2])) if n >= 3 else 0
    n_val = max(1, round(n * SPLIT_FRACTIONS[1])) if n >= 3 else 0
    test, val, train = order[:n_test], order[n_test:n_test + n_val], order[n_test + n_val:]
    return {k: sorted(int(i) for i in v) for k, v in (("train", train), ("val", val), ("test", test))}


def taxonomy_json(n: int, seed: int) -> list[dict]:
    """Pix2Vox-style ShapeNet.json content for n objects per category."""
    entries = []
    for tid, name in taxonomy.CATEGORIES.items():
        s = splits(n, seed, tid)
        entries.append({"taxonomy_id": tid, "taxonomy_name": _PIX2VOX_NAMES.get(name, name),
                        "baseline": baseline(name),
                        **{k: [model_id(seed, tid, i) for i in s[k]] for k in ("train", "val", "test")}})
    return entries


STAMP_FILE = "lego_synth.json"  # the generation parameters, written beside ShapeNet.json


def _stamp(n: int, seed: int) -> dict:
    return {"generator": "lego.data.synth", "format_version": FORMAT_VERSION,
            "objects_per_category": int(n), "seed": int(seed)}


def is_current(out: str | os.PathLike, objects_per_category: int, seed: int = 0) -> bool:
    """Whether `out` holds a finished synthetic dataset made with exactly these parameters."""
    root = Path(out)
    try:
        stamp = json.loads((root / STAMP_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return stamp == _stamp(objects_per_category, seed) and (root / taxonomy.TAXONOMY_FILE).is_file()


MAX_OBJECTS_PER_CATEGORY = 50_000


def partial_dir(out: str | os.PathLike) -> Path:
    """The folder a dataset is built in before it is renamed to `out`."""
    out = Path(out)
    return out.with_name(out.name + ".partial")


def generate(out: str | os.PathLike, objects_per_category: int, seed: int = 0, workers: int | None = None,
             progress: bool = True) -> Path:
    """Write the dataset under `out` (created); returns its root. Skips the work when `out`
    already holds the same request; refuses any other non-empty folder. Runs under a lock beside it
    (.<name>.lock): processes asking at the same time (two tutorials, or `lego data synth` beside a
    tutorial) wait for the first instead of generating into the same folder, then find it made."""
    from lego.atomic import file_lock

    root = Path(out)
    n = int(objects_per_category)
    if n < 1:
        raise UsageError(f"objects per category: {n}, expected at least 1")
    if n > MAX_OBJECTS_PER_CATEGORY:
        raise UsageError(f"objects per category: {n}, expected at most {MAX_OBJECTS_PER_CATEGORY} (ShapeNet's largest "
                         "category has about 8,500; each object is 24 renderings on disk)")
    absolute = Path(os.path.abspath(root))  # "." and "x/.." have a name only once made absolute
    if absolute == absolute.parent:  # "/": no folder beside it to build in, and its lock would be "/..lock"
        raise UsageError(f"--out {out}: the root of the file system; expected a folder to create the dataset in")
    absolute.parent.mkdir(parents=True, exist_ok=True)
    with file_lock(absolute.parent / f".{absolute.name}.lock"):
        return _generate(root if root.name not in ("", ".", "..") else absolute, n, seed, workers, progress)


def _generate(root: Path, n: int, seed: int, workers: int | None, progress: bool) -> Path:
    """`generate` once its lock is held."""
    import shutil
    from multiprocessing import get_context

    from lego.progress import progress as progress_bar

    stamp = _stamp(n, seed)
    if root.exists() and any(root.iterdir()):
        if is_current(root, n, seed):
            return root
        try:
            other = json.loads((root / STAMP_FILE).read_text())
            made = f"holds a synthetic dataset of {other['objects_per_category']} objects per category, seed {other['seed']}"
        except (OSError, ValueError, KeyError, TypeError):
            made = "is not empty and not a finished synthetic dataset"
        raise UsageError(f"{root}: {made}; expected a new or empty folder for {n} objects per category, "
                         f"seed {seed} (delete it, or choose another --out)")
    # built in a sibling folder and renamed when complete: an interrupted run leaves only `<out>.partial`,
    # which the next run deletes and starts again
    work = partial_dir(root)
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    jobs = [(str(work), tid, i, int(seed)) for tid in taxonomy.CATEGORIES for i in range(n)]
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    bar = progress_bar(total=len(jobs), desc="synth", unit="obj", enabled=progress)  # lines when not a terminal
    if workers == 1:
        for j in jobs:
            _job(j)
            bar.update()
    else:
        from lego.workers import init_worker  # workers die with this process, ignore Ctrl-C (the parent stops them)

        with get_context("spawn" if os.name == "nt" else "fork").Pool(workers, initializer=init_worker,
                                                                      initargs=(os.getpid(),)) as pool:
            for _ in pool.imap_unordered(_job, jobs, chunksize=2):
                bar.update()
    bar.close()
    (work / STAMP_FILE).write_text(json.dumps(stamp, indent=2) + "\n")
    (work / taxonomy.TAXONOMY_FILE).write_text(json.dumps(taxonomy_json(n, seed), indent=2))
    if root.exists():
        root.rmdir()  # empty (checked above); os.replace needs the name free or an empty folder
    os.replace(work, root)
    return root


def run(args) -> int:
    """`python -m lego data synth --out DIR --preset NAME --seed S [--workers K] [--objects-per-category N]`."""
    import time

    if args.objects_per_category is not None:
        n = args.objects_per_category
    elif args.preset in PRESETS:
        n = PRESETS[args.preset]
    else:
        raise UsageError(f"--preset {args.preset!r}: unknown dataset preset, expected one of {', '.join(PRESETS)}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: expected at least 1")
    total = n * len(taxonomy.CATEGORIES)
    if is_current(args.out, n, args.seed):
        print(f"{args.out}: already holds these {total} objects ({n} per category, seed {args.seed}); nothing to do")
        return 0
    start = time.perf_counter()
    root = generate(args.out, n, args.seed, args.workers)
    print(f"{root}: {total} objects ({n} per category, seed {args.seed}) in {time.perf_counter() - start:.1f} s")
    return 0
