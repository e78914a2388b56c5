"""Generators of the other R2N2 categories: car, airplane, rifle, lamp, speaker, display, telephone, watercraft.

Frame while building: x front, y up, z across; any units (`lego.data.render.normalise` rescales).
"""

from __future__ import annotations

import math

import numpy as np

from lego.data.render import Part, box, cylinder, hull, rotation
from lego.data.shapes.common import Palette, U, chance, draw_size
from lego.data.shapes.furniture import legs_four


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
        parts += legs_four(rng, d / 2 - 0.03, w / 2 - 0.03, foot, 0.03, pal.second, round_=True)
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
