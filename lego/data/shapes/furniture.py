"""Generators of the furniture categories: chair, table, bench, sofa, cabinet.

Frame while building: x front, y up, z across; any units (`lego.data.render.normalise` rescales).
"""

from __future__ import annotations

import numpy as np

from lego.data.render import Part, box, cylinder, rotation
from lego.data.shapes.common import Palette, U, chance, draw_size


def legs_four(rng, x_half, z_half, top_y, thick, col, round_=False, splay=0.0) -> list[Part]:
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
        parts += legs_four(rng, d / 2 - lt, w / 2 - lt, below, lt, pal.second,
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
        parts += legs_four(rng, lx / 2 - lt - inset * lx / 2, lz / 2 - lt - inset * lz / 2, h - tt, lt,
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
        parts += legs_four(rng, d / 2 - lt, L / 2 - lt, sy - st, lt, pal.second, round_=chance(rng, 0.3))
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
        parts += legs_four(rng, d / 2 - 0.05, L / 2 - 0.05, leg_h, 0.04, pal.accent, round_=True)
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
            parts += legs_four(rng, d / 2 - 0.04, w / 2 - 0.04, foot, 0.05, pal.second, round_=chance(rng, 0.5))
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
