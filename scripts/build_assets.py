#!/usr/bin/env python
"""Procedural asset generator for kitchen_mj.

Builds every mesh (binary STL, via trimesh) and texture (PNG, via numpy/opencv)
used by the kitchen scene, plus ``manifest.json`` describing the meshes.

    python scripts/build_assets.py [--out DIR]      # default: <repo>/assets

Conventions (metres): each mesh's origin is the bottom centre of its footprint
(z=0 is where it rests), +z up.  Long objects lie along +x.  Fixtures face -y.
Objects with two colours are split into parts that share one origin.

Everything is deterministic: fixed RNG seeds, no timestamps, vertices rounded
to 1e-6 m, trimesh's binary STL header is all zeros, PNG written by cv2.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import numpy as np
import trimesh

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO / "assets"

# Per-category triangle budgets (per mesh) and total budget.
BUDGETS = {"food": 400, "utensil": 250, "fixture": 1500, "counter": 600, "agent": 1500}
TOTAL_BUDGET = 20000

TAU = 2.0 * math.pi

# ----------------------------------------------------------------------------
# geometry helpers
# ----------------------------------------------------------------------------


def signed_area(poly):
    p = np.asarray(poly, float)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def earclip(poly):
    """Triangulate a simple 2D polygon; triangles are CCW in the plane."""
    pts = np.asarray(poly, float)
    idx = list(range(len(pts)))
    if signed_area(pts) < 0:
        idx.reverse()

    def cross(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    def inside(p, a, b, c):
        return cross(a, b, p) > 1e-15 and cross(b, c, p) > 1e-15 and cross(c, a, p) > 1e-15

    tris = []
    guard = 0
    while len(idx) > 3:
        guard += 1
        if guard > 10000:
            raise RuntimeError("earclip failed")
        n = len(idx)
        for k in range(n):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = pts[i0], pts[i1], pts[i2]
            if cross(a, b, c) <= 1e-15:
                continue
            if any(inside(pts[j], a, b, c) for j in idx if j not in (i0, i1, i2)):
                continue
            tris.append((i0, i1, i2))
            idx.pop(k)
            break
        else:
            raise RuntimeError("earclip: no ear found (degenerate polygon?)")
    tris.append(tuple(idx))
    return np.array(tris, dtype=np.int64)


def finalize(vertices, faces):
    """Round, merge duplicate vertices, drop degenerate faces, orient outward."""
    v = np.round(np.asarray(vertices, float), 6) + 0.0
    m = trimesh.Trimesh(v, np.asarray(faces, dtype=np.int64), process=False)
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces(height=1e-9))
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if m.volume < 0:
        m.invert()
    return m


def part(m):
    """Normalise an existing trimesh part (e.g. from trimesh.creation)."""
    return finalize(m.vertices, m.faces)


def xform(m, matrix):
    m = m.copy()
    m.apply_transform(matrix)
    if m.volume < 0:
        m.invert()
    return finalize(m.vertices, m.faces)


def move(m, dx=0.0, dy=0.0, dz=0.0):
    return xform(m, trimesh.transformations.translation_matrix([dx, dy, dz]))


def rot(m, angle, axis, point=(0.0, 0.0, 0.0)):
    return xform(m, trimesh.transformations.rotation_matrix(angle, axis, point))


def deform(m, fn):
    v = fn(np.array(m.vertices, float))
    return finalize(v, m.faces)


def box(x0, x1, y0, y1, z0, z1):
    b = trimesh.creation.box(
        extents=[x1 - x0, y1 - y0, z1 - z0],
        transform=trimesh.transformations.translation_matrix(
            [(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2]),
    )
    return part(b)


def lathe(poly, n, a0=0.0, a1=None):
    """Revolve a closed (r, z) polygon about +z.

    Full revolution if ``a1`` is None, else a wedge from a0 to a1 with flat caps.
    Points with r=0 collapse onto the axis (degenerate faces are removed)."""
    poly = np.asarray(poly, float)
    if signed_area(poly) < 0:
        poly = poly[::-1]
    k = len(poly)
    full = a1 is None
    if full:
        angles = a0 + TAU * np.arange(n) / n
    else:
        angles = np.linspace(a0, a1, n + 1)
    na = len(angles)
    c, s = np.cos(angles), np.sin(angles)
    verts = np.zeros((na, k, 3))
    verts[:, :, 0] = c[:, None] * poly[None, :, 0]
    verts[:, :, 1] = s[:, None] * poly[None, :, 0]
    verts[:, :, 2] = poly[None, :, 1]
    verts = verts.reshape(-1, 3)

    def vid(j, i):
        return (j % na) * k + (i % k)

    faces = []
    nseg = n if full else n
    for j in range(nseg):
        for i in range(k):
            a, b, cc, d = vid(j, i), vid(j + 1, i), vid(j + 1, i + 1), vid(j, i + 1)
            faces.append((a, b, cc))
            faces.append((a, cc, d))
    if not full:
        tri = earclip(poly)
        for t in tri:
            faces.append((vid(0, t[0]), vid(0, t[1]), vid(0, t[2])))
            faces.append((vid(n, t[0]), vid(n, t[2]), vid(n, t[1])))
    return finalize(verts, faces)


def cylinder(r, z0, z1, n=16):
    return lathe([(0, z0), (r, z0), (r, z1), (0, z1)], n)


def loft(loops, cap_start=True, cap_end=True):
    """Stitch a sequence of equal-length 3D loops; caps are centroid fans."""
    loops = [np.asarray(lp, float) for lp in loops]
    nl, n = len(loops), len(loops[0])
    verts = list(np.concatenate(loops))
    faces = []
    for k in range(nl - 1):
        for i in range(n):
            a = k * n + i
            b = (k + 1) * n + i
            cc = (k + 1) * n + (i + 1) % n
            d = k * n + (i + 1) % n
            faces.append((a, b, cc))
            faces.append((a, cc, d))
    if cap_start:
        c0 = len(verts)
        verts.append(loops[0].mean(axis=0))
        for i in range(n):
            faces.append((c0, i, (i + 1) % n))
    if cap_end:
        c1 = len(verts)
        verts.append(loops[-1].mean(axis=0))
        base = (nl - 1) * n
        for i in range(n):
            faces.append((c1, base + (i + 1) % n, base + i))
    return finalize(np.array(verts), faces)


def extrude(poly, z0, z1):
    """Extrude a simple 2D polygon (x, y) between z0 and z1."""
    poly = np.asarray(poly, float)
    if signed_area(poly) < 0:
        poly = poly[::-1]
    n = len(poly)
    bot = np.column_stack([poly, np.full(n, z0)])
    top = np.column_stack([poly, np.full(n, z1)])
    verts = np.concatenate([bot, top])
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces.append((i, j, n + j))
        faces.append((i, n + j, n + i))
    for t in earclip(poly):
        faces.append((t[0], t[2], t[1]))
        faces.append((n + t[0], n + t[1], n + t[2]))
    return finalize(verts, faces)


def circle2d(r, n, cx=0.0, cy=0.0, a0=0.0):
    a = a0 + TAU * np.arange(n) / n
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])


def rrect(w, d, r, nc=3, cx=0.0, cy=0.0):
    """Rounded rectangle outline (CCW), w along x, d along y."""
    pts = []
    corners = [(w / 2 - r, -d / 2 + r, -90), (w / 2 - r, d / 2 - r, 0),
               (-w / 2 + r, d / 2 - r, 90), (-w / 2 + r, -d / 2 + r, 180)]
    for (ox, oy, start) in corners:
        for t in np.linspace(0, 90, nc + 1):
            a = math.radians(start + t)
            pts.append((cx + ox + r * math.cos(a), cy + oy + r * math.sin(a)))
    return np.array(pts)


def tube(path, radius, sides=8, caps=True):
    """Sweep a circle along a 3D polyline (parallel-transport frames)."""
    path = np.asarray(path, float)
    m = len(path)
    tang = np.zeros_like(path)
    for i in range(m):
        a = path[max(i - 1, 0)]
        b = path[min(i + 1, m - 1)]
        t = b - a
        tang[i] = t / np.linalg.norm(t)
    ref = np.array([1.0, 0.0, 0.0])
    if abs(tang[0] @ ref) > 0.9:
        ref = np.array([0.0, 1.0, 0.0])
    nrm = np.cross(tang[0], ref)
    nrm /= np.linalg.norm(nrm)
    loops = []
    ang = TAU * np.arange(sides) / sides
    for i in range(m):
        if i > 0:
            axis = np.cross(tang[i - 1], tang[i])
            sn = np.linalg.norm(axis)
            if sn > 1e-12:
                theta = math.atan2(sn, float(tang[i - 1] @ tang[i]))
                R = trimesh.transformations.rotation_matrix(theta, axis / sn)[:3, :3]
                nrm = R @ nrm
        nrm = nrm - (nrm @ tang[i]) * tang[i]
        nrm /= np.linalg.norm(nrm)
        bin_ = np.cross(tang[i], nrm)
        loops.append(path[i] + radius * (np.cos(ang)[:, None] * nrm + np.sin(ang)[:, None] * bin_))
    return loft(loops, caps, caps)


def icosphere(subdiv, radius=1.0):
    return part(trimesh.creation.icosphere(subdivisions=subdiv, radius=radius))


def wave_noise(v, seed, terms, fmin, fmax, amp):
    """Smooth deterministic noise on unit directions v: sum of plane waves."""
    rng = np.random.default_rng(seed)
    out = np.zeros(len(v))
    for _ in range(terms):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        f = rng.uniform(fmin, fmax)
        ph = rng.uniform(0, TAU)
        a = amp * rng.uniform(0.5, 1.0)
        out += a * np.sin(f * (v @ u) + ph)
    return out


def concat(parts):
    return trimesh.util.concatenate(list(parts))


def bounds_of(parts):
    return np.array([np.min([p.bounds[0] for p in parts], axis=0),
                     np.max([p.bounds[1] for p in parts], axis=0)])


def ground(parts, center_xy=True):
    """Shift a group of parts so their joint footprint is centred and rests on z=0."""
    b = bounds_of(parts)
    dx = -(b[0, 0] + b[1, 0]) / 2 if center_xy else 0.0
    dy = -(b[0, 1] + b[1, 1]) / 2 if center_xy else 0.0
    dz = -b[0, 2]
    return [move(p, dx, dy, dz) for p in parts]


# ----------------------------------------------------------------------------
# food
# ----------------------------------------------------------------------------

APPLE_PROFILE = [
    (0.0, 0.006), (0.010, 0.002), (0.020, 0.0), (0.030, 0.005), (0.036, 0.014),
    (0.040, 0.028), (0.040, 0.042), (0.037, 0.055), (0.030, 0.066), (0.020, 0.073),
    (0.011, 0.074), (0.004, 0.068), (0.0, 0.064),
]
APPLE_PROFILE_COARSE = [
    (0.0, 0.006), (0.020, 0.0), (0.036, 0.014), (0.040, 0.035), (0.037, 0.055),
    (0.026, 0.070), (0.011, 0.074), (0.0, 0.064),
]


def make_apple():
    body = lathe(APPLE_PROFILE, 16)
    stem = cylinder(0.0025, 0.060, 0.088, 6)
    stem = rot(stem, math.radians(12), [0, 1, 0], [0, 0, 0.064])
    return body, stem


def make_apple_sliced():
    prof = np.array(APPLE_PROFILE_COARSE)
    c = np.array([0.0, 0.038])
    inner = c + 0.93 * (prof - c)          # flesh, inside the skin
    outer_mid = prof[1:-1]
    inner_mid = inner[1:-1]
    crescent = np.concatenate([outer_mid, inner_mid[::-1]])
    flesh, skin = [], []
    gap = math.radians(4)
    for q in range(4):
        a0 = q * TAU / 4 + gap
        a1 = (q + 1) * TAU / 4 - gap
        beta = (a0 + a1) / 2
        f = lathe(inner, 3, a0, a1)
        s = lathe(crescent, 3, a0, a1)
        u = np.array([math.cos(beta), math.sin(beta), 0.0])
        t = np.array([-math.sin(beta), math.cos(beta), 0.0])
        pivot = 0.035 * u
        parts = []
        for p in (f, s):
            p = rot(p, math.radians(22), t, pivot)
            p = move(p, *(0.012 * u))
            parts.append(p)
        flesh.append(parts[0])
        skin.append(parts[1])
    allp = ground(flesh + skin)
    return concat(allp[:4]), concat(allp[4:])


def bread_section(scale=1.0, n=14):
    """Loaf cross-section in (y, z): boxy bottom, domed top; bottom stays at z=0."""
    w, zc, htop, hbot = 0.06, 0.045, 0.055, 0.045
    pts = []
    for k in range(n):
        phi = -math.pi / 2 + TAU * k / n
        cphi, sphi = math.cos(phi), math.sin(phi)
        e = 2.2 if sphi >= 0 else 5.0
        y = w * math.copysign(abs(cphi) ** (2 / e), cphi)
        zz = zc + (htop if sphi >= 0 else hbot) * math.copysign(abs(sphi) ** (2 / e), sphi)
        pts.append((y * scale, zz * scale ** 0.8))
    return np.array(pts)


def loaf_scale(u):
    return max(0.5, (1.0 - abs(u) ** 3) ** (1.0 / 3.0))


def make_bread():
    L = 0.26
    us = [-1.0, -0.94, -0.78, -0.45, 0.0, 0.45, 0.78, 0.94, 1.0]
    loops = []
    for u in us:
        sec = bread_section(loaf_scale(u * 0.985))
        x = u * L / 2
        loops.append(np.column_stack([np.full(len(sec), x), sec[:, 0], sec[:, 1]]))
    return loft(loops)


def make_bread_sliced():
    n, t, total = 6, 0.034, 0.28
    gap = (total - n * t) / (n - 1)
    slices = []
    for i in range(n):
        x0 = -total / 2 + i * (t + gap)
        u = (x0 + t / 2) / (total / 2)
        sec = bread_section(loaf_scale(u * 0.9))
        # section lies in (y, z); extrude along x
        p = extrude(sec, 0.0, t)              # in (x=y_sec, y=z_sec, z=thickness)
        v = np.array(p.vertices)
        v = np.column_stack([v[:, 2] + x0, v[:, 0], v[:, 1]])
        slices.append(finalize(v, p.faces))
    return concat(ground(slices))


def make_tomato():
    prof = [(0.0, 0.004), (0.016, 0.0), (0.028, 0.006), (0.034, 0.016), (0.035, 0.027),
            (0.033, 0.039), (0.026, 0.050), (0.015, 0.056), (0.005, 0.055), (0.0, 0.052)]
    body = lathe(prof, 16)

    def lobes(v):
        th = np.arctan2(v[:, 1], v[:, 0])
        w = np.clip(np.sin(np.pi * v[:, 2] / 0.056), 0, 1)
        k = 1 + 0.035 * np.cos(5 * th) * w
        v[:, 0] *= k
        v[:, 1] *= k
        return v
    body = deform(body, lobes)
    star = []
    for i in range(10):
        a = math.pi / 2 + TAU * i / 10
        r = 0.017 if i % 2 == 0 else 0.005
        star.append((r * math.cos(a), r * math.sin(a)))
    calyx = extrude(star, 0.0545, 0.0575)
    calyx = deform(calyx, lambda v: np.column_stack(
        [v[:, 0], v[:, 1], v[:, 2] - 0.012 * (v[:, 0] ** 2 + v[:, 1] ** 2) / 0.017 ** 2 * 0.2]))
    stem = cylinder(0.0022, 0.055, 0.066, 6)
    return body, concat([calyx, stem])


def shingles(make_disk, count, step, tilt):
    parts = []
    for i in range(count):
        d = make_disk(i)
        d = rot(d, tilt, [0, 1, 0])
        d = move(d, (i - (count - 1) / 2) * step, 0.0, i * 0.004)
        parts.append(d)
    return concat(ground(parts))


def make_tomato_sliced():
    return shingles(lambda i: cylinder(0.033, 0.0, 0.008, 16), 4, 0.022, math.radians(-8))


def make_potato():
    ico = icosphere(2)
    v = np.array(ico.vertices)
    r = 1.0 + wave_noise(v, 11, 6, 1.5, 3.5, 0.05) + wave_noise(v, 12, 4, 5.0, 7.0, 0.015)
    v = v * r[:, None] * np.array([0.05, 0.0325, 0.0275])
    v[:, 2] += 0.01 * (v[:, 0] / 0.05) ** 2   # slight banana bend
    m = finalize(v, ico.faces)
    return ground([m])[0]


def make_potato_sliced():
    def disk(i):
        d = cylinder(0.026 - 0.001 * abs(i - 2), 0.0, 0.008, 12)
        return deform(d, lambda v: v * np.array([1.2, 0.85, 1.0]))
    return shingles(disk, 5, 0.016, math.radians(-8))


def make_lettuce():
    ico = icosphere(2)
    v = np.array(ico.vertices)
    th = np.arctan2(v[:, 1], v[:, 0])
    r = (1.0 + 0.06 * np.sin(7 * th + 3.0 * v[:, 2])
         + wave_noise(v, 21, 8, 4.0, 9.0, 0.035) + wave_noise(v, 22, 3, 1.0, 2.0, 0.04))
    v = v * r[:, None] * np.array([0.072, 0.072, 0.068])
    v[:, 2] = np.maximum(v[:, 2], -0.055)
    m = finalize(v, ico.faces)
    return ground([m])[0]


def make_lettuce_sliced():
    rng = np.random.default_rng(31)
    chunks = []
    for i in range(7):
        nvert = 12
        rbase = rng.uniform(0.018, 0.026)
        pts = []
        for k in range(nvert):
            a = TAU * k / nvert + rng.uniform(-0.15, 0.15)
            r = rbase * (1.0 if k % 2 == 0 else 0.78) * rng.uniform(0.85, 1.15)
            pts.append((r * math.cos(a), r * math.sin(a) * 0.8))
        ch = extrude(pts, 0.0, 0.005)
        curv = rng.uniform(8.0, 18.0)
        ch = deform(ch, lambda v, c=curv: np.column_stack(
            [v[:, 0], v[:, 1], v[:, 2] + c * (v[:, 0] ** 2 + v[:, 1] ** 2)]))
        ch = rot(ch, rng.uniform(0, TAU), [0, 0, 1])
        ch = rot(ch, rng.uniform(-0.45, 0.45), [1, 0, 0])
        ch = rot(ch, rng.uniform(-0.45, 0.45), [0, 1, 0])
        ang = TAU * i / 7 + rng.uniform(-0.3, 0.3)
        rad = 0.0 if i == 0 else rng.uniform(0.025, 0.045)
        ch = move(ch, rad * math.cos(ang), rad * math.sin(ang), 0.006 * (i % 3) + (0.012 if i == 0 else 0.0))
        chunks.append(ch)
    return concat(ground(chunks))


# ----------------------------------------------------------------------------
# utensils and tableware
# ----------------------------------------------------------------------------


def outline_from_widths(xs, hws, tip=None):
    """Symmetric outline about y=0 from stations xs and half-widths hws."""
    top = [(x, h) for x, h in zip(xs, hws)]
    bot = [(x, -h) for x, h in zip(xs, hws)][::-1]
    return np.array(top + bot)


def make_spoon():
    dish = [(0.0, 0.0), (0.012, 0.0015), (0.018, 0.006), (0.020, 0.011),
            (0.018, 0.0115), (0.011, 0.0045), (0.0, 0.0025)]
    bowl = lathe(dish, 12)
    bowl = deform(bowl, lambda v: v * np.array([1.5, 1.0, 1.0]))
    bowl = move(bowl, 0.055, 0, 0)
    xs = [-0.085, -0.083, -0.078, -0.06, -0.02, 0.012, 0.03]
    hw = [0.0035, 0.0072, 0.0092, 0.0095, 0.0062, 0.003, 0.003]
    handle = extrude(outline_from_widths(xs, hw), 0.0, 0.0028)
    handle = deform(handle, lambda v: np.column_stack(
        [v[:, 0], v[:, 1], v[:, 2] + 0.0085 + 0.08 * (0.03 - v[:, 0]) / 0.115 * 0.1]))
    return concat(ground([bowl, handle]))


def make_fork():
    pts = []
    # handle / neck, upper side (+y) going +x
    xs = [-0.09, -0.088, -0.083, -0.06, -0.02, 0.02, 0.032, 0.045]
    hw = [0.0035, 0.0072, 0.009, 0.0093, 0.006, 0.0032, 0.006, 0.0125]
    top = [(x, h) for x, h in zip(xs, hw)]
    # tines: 4 tines across y in [-0.0125, 0.0125]
    tw, gw = 0.0043, (0.025 - 4 * 0.0043) / 3
    tines = []
    ytop = 0.0125
    for k in range(4):
        y1 = ytop - k * (tw + gw)
        y0 = y1 - tw
        tines.append((y1, y0))
    head = []
    for k, (y1, y0) in enumerate(tines):
        head.append((0.088, y1))
        head.append((0.09, (y1 + y0) / 2))
        head.append((0.088, y0))
        if k < 3:
            head.append((0.052, y0 - 0.0003))
            head.append((0.052, tines[k + 1][0] + 0.0003))
    bot = [(x, -h) for x, h in zip(xs, hw)][::-1]
    pts = top + head + bot
    fork = extrude(pts, 0.0, 0.003)
    fork = deform(fork, lambda v: np.column_stack(
        [v[:, 0], v[:, 1], v[:, 2] + np.clip((0.03 - v[:, 0]) / 0.06, 0, 1) * 0.008
         + np.clip((v[:, 0] - 0.06) / 0.03, 0, 1) * 0.003]))
    return concat(ground([fork]))


def bar_loft(x0, x1, w0, w1, h0, h1, zc0, zc1, stations=4, r=0.35, n=2):
    """A rounded-rectangle bar along x whose section varies linearly."""
    loops = []
    for k in range(stations):
        t = k / (stations - 1)
        x = x0 + (x1 - x0) * t
        w = w0 + (w1 - w0) * t
        h = h0 + (h1 - h0) * t
        zc = zc0 + (zc1 - zc0) * t
        sec = rrect(w, h, r * min(w, h), n)
        loops.append(np.column_stack([np.full(len(sec), x), sec[:, 0], sec[:, 1] + zc]))
    return loft(loops)


def make_spatula():
    blade = [(0.055, 0.012), (0.06, 0.03), (0.068, 0.04), (0.136, 0.04), (0.143, 0.036),
             (0.145, 0.028), (0.145, -0.028), (0.143, -0.036), (0.136, -0.04), (0.068, -0.04),
             (0.06, -0.03), (0.055, -0.012), (0.02, -0.006), (0.02, 0.006)]
    head = extrude(blade, 0.0, 0.003)
    head = deform(head, lambda v: np.column_stack(
        [v[:, 0], v[:, 1], v[:, 2] + np.clip((0.06 - v[:, 0]) / 0.04, 0, 1) * 0.0075]))
    handle = bar_loft(-0.145, 0.03, 0.026, 0.016, 0.018, 0.012, 0.009, 0.009, stations=5)
    parts = ground([head, handle])
    return parts[0], parts[1]


def make_knife():
    blade_pts = [(-0.03, 0.011), (0.05, 0.011), (0.10, 0.008), (0.125, 0.004), (0.135, 0.0),
                 (0.12, -0.006), (0.09, -0.016), (0.04, -0.026), (0.0, -0.03), (-0.02, -0.03),
                 (-0.03, -0.026)]
    blade = extrude(blade_pts, 0.0085, 0.0115)
    handle = bar_loft(-0.135, -0.025, 0.024, 0.022, 0.02, 0.018, 0.01, 0.01, stations=4)
    handle = move(handle, 0.0, -0.0095, 0.0)   # in line with the blade's heel
    parts = ground([blade, handle])
    return parts[0], parts[1]


def make_butterknife():
    tip = [(0.09 + 0.01 * math.cos(a), 0.01 * math.sin(a)) for a in np.linspace(math.pi / 2, -math.pi / 2, 7)]
    blade_pts = [(-0.02, 0.008)] + tip + [(-0.02, -0.008)]
    blade_pts = [(x, y) for (x, y) in blade_pts]
    blade = extrude(blade_pts, 0.004, 0.0065)
    handle = bar_loft(-0.1, -0.015, 0.016, 0.012, 0.011, 0.009, 0.0055, 0.0052, stations=4)
    return concat(ground([blade, handle]))


def make_plate():
    prof = [(0.0, 0.0), (0.08, 0.0), (0.12, 0.021), (0.12, 0.025), (0.115, 0.025),
            (0.075, 0.006), (0.0, 0.006)]
    return lathe(prof, 20)


def make_pot():
    prof = [(0.0, 0.0), (0.11, 0.0), (0.11, 0.124), (0.113, 0.13), (0.104, 0.13),
            (0.104, 0.006), (0.0, 0.006)]
    body = lathe(prof, 20)
    handles = []
    for sgn in (1, -1):
        pts = []
        for t in np.linspace(-math.pi / 2, math.pi / 2, 7):
            pts.append((sgn * (0.106 + 0.032 * math.cos(t)), 0.03 * math.sin(t), 0.108))
        handles.append(tube(pts, 0.005, 6))
    return body, concat(handles)


def make_pan():
    prof = [(0.0, 0.0), (0.11, 0.0), (0.13, 0.05), (0.124, 0.05), (0.105, 0.006), (0.0, 0.006)]
    body = lathe(prof, 24)
    handle = bar_loft(-0.122, -0.305, 0.024, 0.03, 0.014, 0.012, 0.040, 0.058, stations=5)
    return body, handle


def make_shaker():
    body = lathe([(0.0, 0.0), (0.02, 0.0), (0.018, 0.08), (0.0, 0.08)], 16)
    cap = lathe([(0.0, 0.077), (0.0188, 0.077), (0.0188, 0.083), (0.0165, 0.089),
                 (0.01, 0.0935), (0.0, 0.095)], 16)
    return body, cap


def make_mug():
    body = lathe([(0.0, 0.0), (0.04, 0.0), (0.04, 0.095), (0.0355, 0.095),
                  (0.0355, 0.006), (0.0, 0.006)], 20)
    pts = [(0.036 + 0.025 * math.cos(t), 0.0, 0.05 + 0.027 * math.sin(t))
           for t in np.linspace(-math.pi / 2, math.pi / 2, 7)]
    handle = tube(pts, 0.0055, 6)
    return concat([body, handle])


# ----------------------------------------------------------------------------
# fixtures
# ----------------------------------------------------------------------------


def bar_handle(x, z, length, vertical, y_face=-0.30, depth=0.024, thick=0.012):
    """Bar handle on a front face at y=y_face: bar + two standoffs."""
    yb1 = y_face - depth + thick
    yb0 = y_face - depth
    half = length / 2
    if vertical:
        bar = box(x - thick / 2, x + thick / 2, yb0, yb1, z - half, z + half)
        s1 = box(x - 0.004, x + 0.004, yb1, y_face + 0.002, z - half + 0.01, z - half + 0.02)
        s2 = box(x - 0.004, x + 0.004, yb1, y_face + 0.002, z + half - 0.02, z + half - 0.01)
    else:
        bar = box(x - half, x + half, yb0, yb1, z - thick / 2, z + thick / 2)
        s1 = box(x - half + 0.01, x - half + 0.02, yb1, y_face + 0.002, z - 0.004, z + 0.004)
        s2 = box(x + half - 0.02, x + half - 0.01, yb1, y_face + 0.002, z - 0.004, z + 0.004)
    return [bar, s1, s2]


def front_panel(x0, x1, z0, z1, y_front=-0.30, slab=0.014, raise_=0.006, inset=0.03):
    """Door/drawer front: slab plus a raised centre panel."""
    parts = [box(x0, x1, y_front + raise_, y_front + raise_ + slab, z0, z1)]
    ins = min(inset, (x1 - x0) / 5, (z1 - z0) / 5)
    parts.append(box(x0 + ins, x1 - ins, y_front, y_front + raise_, z0 + ins, z1 - ins))
    return parts


def make_cabinet(L, ncol, drawer="real", D=0.60, H=0.86):
    """Counter cabinet body + handles. drawer: 'real', 'false' (sink) or None."""
    yf = -D / 2
    body = [box(-L / 2, L / 2, yf + 0.07, D / 2, 0.0, 0.10),                # toe kick
            box(-L / 2, L / 2, yf + 0.02, D / 2, 0.10, H)]                  # carcass
    handles = []
    g = 0.003
    w = L / ncol
    zsplit = H - 0.16
    if drawer == "false":
        body += front_panel(-L / 2 + g, L / 2 - g, zsplit + g, H - g)
    for c in range(ncol):
        x0 = -L / 2 + c * w + g
        x1 = -L / 2 + (c + 1) * w - g
        xc = (x0 + x1) / 2
        if drawer == "real":
            body += front_panel(x0, x1, zsplit + g, H - g)
            handles += bar_handle(xc, (zsplit + H) / 2, min(0.22, 0.5 * (x1 - x0)), False)
        ztop = zsplit - g if drawer else H - g
        body += front_panel(x0, x1, 0.10 + g, ztop)
        if ncol == 1:
            hx = x1 - 0.05
        else:
            hx = x1 - 0.05 if c % 2 == 0 else x0 + 0.05
        handles += bar_handle(hx, ztop - 0.12, 0.14, True)
    return concat(body), concat(handles)


def make_sink_top():
    hx0, hx1, hy0, hy1 = -0.23, 0.23, 0.02 - 0.19, 0.02 + 0.19
    z0, z1 = 0.86, 0.90
    return concat([box(-0.3, 0.3, -0.3, hy0, z0, z1), box(-0.3, 0.3, hy1, 0.3, z0, z1),
                   box(-0.3, hx0, hy0, hy1, z0, z1), box(hx1, 0.3, hy0, hy1, z0, z1)])


def make_sink_basin():
    cy = 0.02
    outer = rrect(0.46, 0.38, 0.03, 2, 0.0, cy)
    inner = rrect(0.44, 0.36, 0.02, 2, 0.0, cy)

    def at(p, z):
        return np.column_stack([p, np.full(len(p), z)])
    return loft([at(outer, 0.72), at(outer, 0.90), at(inner, 0.90), at(inner, 0.73)])


def make_faucet():
    body = cylinder(0.022, 0.0, 0.10, 12)
    path = [(0.0, 0.0, 0.09), (0.0, 0.0, 0.30)]
    for phi in np.linspace(0, math.pi, 9)[1:]:
        path.append((0.0, -0.085 + 0.085 * math.cos(phi), 0.30 + 0.085 * math.sin(phi)))
    path.append((0.0, -0.17, 0.262))
    pipe = tube(path, 0.011, 8)
    lever = box(-0.006, 0.006, 0.0, 0.075, -0.004, 0.004)
    lever = rot(lever, math.radians(30), [1, 0, 0])
    lever = move(lever, 0.0, 0.008, 0.098)
    water = cylinder(0.0075, 0.005, 0.255, 8)
    water = move(water, 0.0, -0.17, 0.0)
    return concat([body, pipe, lever]), water


def make_stove():
    W, D, H = 0.75, 0.65, 0.86
    yf = -D / 2
    parts = [box(-W / 2, W / 2, yf + 0.02, D / 2, 0.0, H)]
    # bottom drawer
    parts.append(box(-W / 2 + 0.01, W / 2 - 0.01, yf + 0.002, yf + 0.02, 0.02, 0.14))
    # oven door frame around the window opening
    dx0, dx1, dz0, dz1 = -W / 2 + 0.01, W / 2 - 0.01, 0.16, 0.70
    wx0, wx1, wz0, wz1 = -0.24, 0.24, 0.30, 0.56
    yd0, yd1 = yf, yf + 0.02
    parts += [box(dx0, dx1, yd0, yd1, dz0, wz0), box(dx0, dx1, yd0, yd1, wz1, dz1),
              box(dx0, wx0, yd0, yd1, wz0, wz1), box(wx1, dx1, yd0, yd1, wz0, wz1)]
    # control strip (knobs go on its face at y = -0.325)
    parts.append(box(-W / 2, W / 2, yf, yf + 0.02, 0.72, H))
    # door handle
    parts += bar_handle(0.0, 0.655, 0.56, False, y_face=yf, depth=0.035, thick=0.016)
    body = concat(parts)
    window = box(wx0, wx1, yf + 0.006, yf + 0.012, wz0, wz1)
    top = box(-W / 2, W / 2, -D / 2, D / 2, 0.86, 0.90)
    ring = lathe([(0.088, 0.0), (0.1, 0.0), (0.1, 0.012), (0.088, 0.012)], 20)
    spokes = [box(-0.095, 0.095, -0.004, 0.004, 0.004, 0.015),
              box(-0.004, 0.004, -0.095, 0.095, 0.004, 0.015)]
    cap = cylinder(0.035, 0.0, 0.01, 12)
    burner = concat([ring] + spokes + [cap])
    kn = lathe([(0.0, 0.0), (0.02, 0.0), (0.02, 0.017), (0.017, 0.022), (0.0, 0.022)], 16)
    ridge = box(-0.003, 0.003, -0.017, 0.017, 0.02, 0.03)
    knob = rot(concat([kn, ridge]), math.pi / 2, [1, 0, 0])
    knob = part(knob)
    glow = cylinder(0.085, 0.0, 0.004, 24)
    return body, window, top, burner, knob, glow


def make_fridge():
    W, D, H = 0.80, 0.70, 1.80
    yf = -D / 2
    parts = [box(-W / 2, W / 2, yf + 0.06, D / 2, 0.0, 0.06),
             box(-W / 2, W / 2, yf + 0.02, D / 2, 0.06, H)]
    g = 0.006
    zs = 1.20
    parts += [box(-W / 2 + g, W / 2 - g, yf, yf + 0.02, 0.06 + g, zs - g),
              box(-W / 2 + g, W / 2 - g, yf, yf + 0.02, zs + g, H - g)]
    handles = (bar_handle(0.33, 1.34, 0.2, True, y_face=yf, depth=0.045, thick=0.02)
               + bar_handle(0.33, 0.98, 0.36, True, y_face=yf, depth=0.045, thick=0.02))
    return concat(parts), concat(handles)


def make_table():
    L, W, top, t = 1.40, 0.90, 0.75, 0.04
    parts = [box(-L / 2, L / 2, -W / 2, W / 2, top - t, top)]
    lx, ly, s = L / 2 - 0.07, W / 2 - 0.07, 0.025
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(box(sx * lx - s, sx * lx + s, sy * ly - s, sy * ly + s, 0.0, top - t))
    zb0, zb1 = top - t - 0.08, top - t
    parts += [box(-lx + s, lx - s, -ly - 0.01, -ly + 0.01, zb0, zb1),
              box(-lx + s, lx - s, ly - 0.01, ly + 0.01, zb0, zb1),
              box(-lx - 0.01, -lx + 0.01, -ly + s, ly - s, zb0, zb1),
              box(lx - 0.01, lx + 0.01, -ly + s, ly - s, zb0, zb1)]
    return concat(parts)


def make_trashcan():
    prof = [(0.0, 0.0), (0.135, 0.0), (0.145, 0.43), (0.15, 0.45), (0.14, 0.45),
            (0.126, 0.012), (0.0, 0.012)]
    can = lathe(prof, 28)
    pedal = box(-0.04, 0.04, -0.165, -0.125, 0.01, 0.03)
    return concat([can, pedal])


def make_microwave():
    W, D, H = 0.50, 0.38, 0.30
    yf = -D / 2
    body = [box(-W / 2, W / 2, yf + 0.01, D / 2, 0.0, H)]
    # front frame around the door and panel recesses
    body += [box(-W / 2, W / 2, yf, yf + 0.01, H - 0.02, H),
             box(-W / 2, W / 2, yf, yf + 0.01, 0.0, 0.02),
             box(-W / 2, -W / 2 + 0.015, yf, yf + 0.01, 0.02, H - 0.02),
             box(0.095, 0.105, yf, yf + 0.01, 0.02, H - 0.02),
             box(W / 2 - 0.008, W / 2, yf, yf + 0.01, 0.02, H - 0.02)]
    # recessed door (front face at y = -0.186) framing the window
    wx0, wx1, wz0, wz1 = -0.22, 0.08, 0.05, 0.25
    d0, d1 = yf + 0.004, yf + 0.01
    body += [box(-0.232, 0.092, d0, d1, 0.023, wz0), box(-0.232, 0.092, d0, d1, wz1, 0.277),
             box(-0.232, wx0, d0, d1, wz0, wz1), box(wx1, 0.092, d0, d1, wz0, wz1)]
    body += [box(0.079, 0.089, yf - 0.006, d0, 0.07, 0.23)]   # door pull
    window = box(wx0, wx1, yf + 0.006, yf + 0.008, wz0, wz1)
    light = box(wx0 + 0.004, wx1 - 0.004, yf + 0.0084, yf + 0.0096, wz0 + 0.004, wz1 - 0.004)
    panel = [box(0.106, 0.241, yf + 0.004, yf + 0.01, 0.022, 0.278)]
    panel.append(box(0.12, 0.227, yf + 0.001, yf + 0.004, 0.225, 0.26))      # display
    for row in range(4):
        for col in range(3):
            x = 0.135 + col * 0.0385
            z = 0.19 - row * 0.032
            panel.append(box(x - 0.012, x + 0.012, yf + 0.0, yf + 0.004, z - 0.009, z + 0.009))
    dial = cylinder(0.02, 0.0, 0.008, 14)
    dial = rot(dial, math.pi / 2, [1, 0, 0])
    panel.append(move(dial, 0.1735, yf + 0.004, 0.05))
    return concat(body), window, light, concat(panel)


def make_toaster():
    W, D = 0.28, 0.18
    z_low, z_top = 0.17, 0.20

    def at(p, z):
        return np.column_stack([p, np.full(len(p), z)])
    lower = loft([at(rrect(W - 0.02, D - 0.02, 0.022, 3), 0.0),
                  at(rrect(W, D, 0.03, 3), 0.012),
                  at(rrect(W, D, 0.03, 3), z_low)])
    sx = 0.11
    outline = rrect(W, D, 0.03, 3)
    right = [p for p in outline if p[0] >= sx - 1e-9]
    # order so the polygon is simple: start at the lowest-y point on the cut
    right = sorted(right, key=lambda p: math.atan2(p[1], p[0] - sx + 1e-6))
    right = np.array(right)
    endr = extrude(right, z_low - 0.001, z_top)
    endl = deform(endr, lambda v: v * np.array([-1.0, 1.0, 1.0]))
    slots = [(-0.055, -0.025), (0.025, 0.055)]
    bars = [box(-sx, sx, -D / 2, slots[0][0], z_low - 0.001, z_top),
            box(-sx, sx, slots[0][1], slots[1][0], z_low - 0.001, z_top),
            box(-sx, sx, slots[1][1], D / 2, z_low - 0.001, z_top)]
    body = concat([lower, endr, endl] + bars)
    glow = concat([box(-sx + 0.006, sx - 0.006, y0 + 0.001, y1 - 0.001, z_low + 0.002, z_low + 0.016)
                   for (y0, y1) in slots])
    lever = concat([box(0.09, 0.12, -D / 2 - 0.03, -D / 2 - 0.008, 0.125, 0.138),
                    box(0.1, 0.11, -D / 2 - 0.008, -D / 2 + 0.002, 0.127, 0.136)])
    return body, glow, lever


def make_coffee_machine():
    parts = [box(-0.11, 0.11, -0.15, 0.15, 0.0, 0.03),          # base
             box(-0.11, 0.11, 0.03, 0.15, 0.03, 0.285),         # back column
             box(-0.11, 0.11, -0.15, 0.15, 0.28, 0.35),         # head
             box(-0.09, 0.09, -0.14, 0.02, 0.03, 0.042),        # drip tray
             box(-0.09, 0.09, -0.142, -0.13, 0.03, 0.05)]       # tray lip
    group = move(cylinder(0.032, 0.0, 0.028, 14), 0.0, -0.07, 0.252)
    spout = move(cylinder(0.008, 0.0, 0.03, 8), 0.0, -0.07, 0.225)
    handle = box(-0.01, 0.01, -0.15, -0.1, 0.255, 0.268)
    body = concat(parts + [group, spout, handle])
    led = cylinder(0.007, 0.0, 0.004, 12)
    led = rot(led, math.pi / 2, [1, 0, 0])
    led = move(led, 0.06, -0.1495, 0.315)
    return body, led


def make_lamp():
    base = lathe([(0.0, 0.0), (0.15, 0.0), (0.15, 0.012), (0.125, 0.028), (0.03, 0.038),
                  (0.0, 0.038)], 24)
    pole = cylinder(0.012, 0.03, 1.45, 10)
    spokes = []
    for k in range(3):
        sp = box(0.0, 0.16, -0.004, 0.004, 1.442, 1.45)
        spokes.append(rot(sp, TAU * k / 3 + math.pi / 6, [0, 0, 1]))
    shade = lathe([(0.2, 1.30), (0.125, 1.60), (0.121, 1.60), (0.196, 1.30)], 32)
    bulb = move(icosphere(1, 0.04), 0.0, 0.0, 1.40)
    return concat([base, pole] + spokes), shade, bulb


# ----------------------------------------------------------------------------
# agent
# ----------------------------------------------------------------------------


def make_robot_hand():
    wrist = rot(cylinder(0.025, -0.012, 0.0, 12), math.pi / 2, [0, 1, 0])   # along +x
    palm = box(0.0, 0.04, -0.035, 0.035, -0.018, 0.018)
    fingers = [box(0.04, 0.10, 0.016, 0.03, -0.012, 0.012),
               box(0.04, 0.10, -0.03, -0.016, -0.012, 0.012),
               box(0.085, 0.10, 0.009, 0.016, -0.010, 0.010),   # finger pads
               box(0.085, 0.10, -0.016, -0.009, -0.010, 0.010)]
    return concat([wrist, palm] + fingers)


def make_robot_body():
    base = lathe([(0.0, 0.02), (0.19, 0.02), (0.2, 0.04), (0.2, 0.23), (0.18, 0.25),
                  (0.0, 0.25)], 24)
    wheels = []
    for sy in (-1, 1):
        w = rot(cylinder(0.045, -0.02, 0.02, 12), math.pi / 2, [1, 0, 0])
        wheels.append(move(w, 0.0, sy * 0.15, 0.045))
    caster = move(icosphere(1, 0.02), 0.14, 0.0, 0.02)
    mast = box(-0.05, 0.05, -0.05, 0.05, 0.25, 1.45)
    shoulder = box(-0.05, 0.09, -0.07, 0.07, 1.02, 1.10)
    neck = cylinder(0.03, 1.43, 1.46, 10)
    head = box(-0.08, 0.08, -0.11, 0.11, 1.45, 1.60)
    eyes = []
    for sy in (-1, 1):
        e = rot(cylinder(0.02, 0.0, 0.012, 10), math.pi / 2, [0, 1, 0])
        eyes.append(move(e, 0.08, sy * 0.05, 1.54))
    return concat([base, caster, mast, shoulder, neck, head] + wheels + eyes)


# ----------------------------------------------------------------------------
# registry
# ----------------------------------------------------------------------------

SILVER = [0.8, 0.8, 0.82, 1.0]
STEEL = [0.7, 0.7, 0.72, 1.0]
CREAM = [0.92, 0.9, 0.85, 1.0]
BLACK = [0.1, 0.1, 0.1, 1.0]


def build_meshes():
    """Return an ordered dict: name -> (trimesh, rgba, category)."""
    M = {}

    def add(name, mesh, rgba, cat):
        M[name] = (mesh, [float(c) for c in (list(rgba) + [1.0])[:4]], cat)

    apple, stem = make_apple()
    add("apple", apple, [0.75, 0.08, 0.08], "food")
    add("apple_stem", stem, [0.4, 0.25, 0.1], "food")
    fl, sk = make_apple_sliced()
    add("apple_sliced", fl, [0.95, 0.9, 0.7], "food")
    add("apple_sliced_skin", sk, [0.75, 0.08, 0.08], "food")
    add("bread", make_bread(), [0.7, 0.45, 0.2], "food")
    add("bread_sliced", make_bread_sliced(), [0.93, 0.85, 0.65], "food")
    tom, tstem = make_tomato()
    add("tomato", tom, [0.9, 0.15, 0.1], "food")
    add("tomato_stem", tstem, [0.2, 0.6, 0.15], "food")
    add("tomato_sliced", make_tomato_sliced(), [0.9, 0.3, 0.2], "food")
    add("potato", make_potato(), [0.6, 0.45, 0.25], "food")
    add("potato_sliced", make_potato_sliced(), [0.95, 0.9, 0.6], "food")
    add("lettuce", make_lettuce(), [0.35, 0.7, 0.2], "food")
    add("lettuce_sliced", make_lettuce_sliced(), [0.5, 0.8, 0.3], "food")

    add("spoon", make_spoon(), SILVER, "utensil")
    add("fork", make_fork(), SILVER, "utensil")
    sh, shh = make_spatula()
    add("spatula_head", sh, [0.1, 0.1, 0.1], "utensil")
    add("spatula_handle", shh, [0.6, 0.4, 0.2], "utensil")
    kb, kh = make_knife()
    add("knife_blade", kb, SILVER, "utensil")
    add("knife_handle", kh, [0.95, 0.8, 0.1], "utensil")
    add("butterknife", make_butterknife(), SILVER, "utensil")
    add("plate", make_plate(), [0.15, 0.15, 0.2], "utensil")
    pb, ph = make_pot()
    add("pot_body", pb, [0.6, 0.6, 0.62], "utensil")
    add("pot_handles", ph, BLACK, "utensil")
    pnb, pnh = make_pan()
    add("pan_body", pnb, [0.12, 0.12, 0.12], "utensil")
    add("pan_handle", pnh, [0.2, 0.15, 0.1], "utensil")
    shb, shc = make_shaker()
    add("shaker_body", shb, [0.95, 0.95, 0.95], "utensil")
    add("shaker_cap", shc, SILVER, "utensil")
    add("mug", make_mug(), [0.2, 0.4, 0.8], "utensil")

    for L in (0.60, 0.50, 0.45, 2.20):
        ncol = 4 if L > 2 else 1
        body, handles = make_cabinet(L, ncol, "real")
        tag = f"counter_{int(round(L * 100)):03d}"
        add(tag, body, CREAM, "counter")
        add(tag + "_handles", handles, STEEL, "counter")
    body, handles = make_cabinet(0.60, 2, "false")
    add("sink_cabinet", body, CREAM, "counter")
    add("sink_cabinet_handles", handles, STEEL, "counter")
    add("sink_top", make_sink_top(), [0.35, 0.35, 0.37], "fixture")
    add("sink_basin", make_sink_basin(), [0.7, 0.7, 0.72], "fixture")
    fa, fw = make_faucet()
    add("faucet", fa, [0.85, 0.85, 0.88], "fixture")
    add("faucet_water", fw, [0.4, 0.6, 1.0, 0.6], "fixture")
    sb, sw, st, sburn, sknob, sglow = make_stove()
    add("stove_body", sb, [0.88, 0.88, 0.9], "fixture")
    add("stove_window", sw, [0.05, 0.05, 0.08], "fixture")
    add("stove_top", st, [0.08, 0.08, 0.08], "fixture")
    add("stove_burner", sburn, [0.25, 0.25, 0.25], "fixture")
    add("stove_knob", sknob, [0.15, 0.15, 0.15], "fixture")
    add("stove_burner_glow", sglow, [0.2, 0.2, 0.2], "fixture")
    fb, fh = make_fridge()
    add("fridge_body", fb, [0.95, 0.95, 0.95], "fixture")
    add("fridge_handles", fh, SILVER, "fixture")
    add("table", make_table(), [0.97, 0.97, 0.97], "fixture")
    add("trashcan", make_trashcan(), [0.5, 0.5, 0.5], "fixture")
    mb, mw, ml, mp = make_microwave()
    add("microwave_body", mb, [0.15, 0.15, 0.15], "fixture")
    add("microwave_window", mw, [0.05, 0.05, 0.08], "fixture")
    add("microwave_light", ml, [0.2, 0.2, 0.15], "fixture")
    add("microwave_panel", mp, [0.5, 0.5, 0.52], "fixture")
    tb, tg, tl = make_toaster()
    add("toaster_body", tb, [0.75, 0.75, 0.78], "fixture")
    add("toaster_slots_glow", tg, [0.15, 0.15, 0.15], "fixture")
    add("toaster_lever", tl, BLACK, "fixture")
    cb, cl = make_coffee_machine()
    add("coffee_machine_body", cb, [0.12, 0.12, 0.12], "fixture")
    add("coffee_machine_led", cl, [0.1, 0.3, 0.1], "fixture")
    lb, ls, lbulb = make_lamp()
    add("lamp_base", lb, BLACK, "fixture")
    add("lamp_shade", ls, [0.95, 0.9, 0.75], "fixture")
    add("lamp_bulb", lbulb, [1.0, 1.0, 0.9], "fixture")
    add("robot_hand", make_robot_hand(), [0.8, 0.8, 0.8], "agent")
    add("robot_body", make_robot_body(), [0.85, 0.85, 0.88], "agent")
    return M


# ----------------------------------------------------------------------------
# textures
# ----------------------------------------------------------------------------


def _wrap_blur(img, sigma):
    """Gaussian blur with periodic boundary (so textures tile seamlessly)."""
    pad = int(3 * sigma) + 1
    p = np.pad(img, [(pad, pad), (pad, pad)] + [(0, 0)] * (img.ndim - 2), mode="wrap")
    p = cv2.GaussianBlur(p, (0, 0), sigma)
    return p[pad:-pad, pad:-pad]


def _to_png(rgb):
    rgb = np.clip(np.round(rgb), 0, 255).astype(np.uint8)
    return rgb[..., ::-1].copy()   # cv2 wants BGR


def tex_floor_tiles(size=256, n=4):
    rng = np.random.default_rng(101)
    tile = size // n
    base = np.array([222.0, 201.0, 166.0])
    img = np.zeros((size, size, 3))
    for i in range(n):
        for j in range(n):
            img[i * tile:(i + 1) * tile, j * tile:(j + 1) * tile] = base + rng.uniform(-8, 8) + rng.uniform(-1.5, 1.5, 3)
    mott = _wrap_blur(rng.normal(0, 1, (size, size)).astype(np.float32), 6.0)
    mott = mott / (np.abs(mott).max() + 1e-9)
    img += 8.0 * mott[..., None]
    img += rng.normal(0, 1.5, (size, size, 1))
    coord = np.arange(size) % tile
    grout = (coord < 2) | (coord >= tile - 2)
    gmask = grout[:, None] | grout[None, :]
    img[gmask] = np.array([150.0, 140.0, 126.0]) + rng.normal(0, 3, (int(gmask.sum()), 1))
    return _to_png(img)


def tex_wall_paint(size=256):
    rng = np.random.default_rng(202)
    base = np.array([224.0, 230.0, 206.0])
    n1 = _wrap_blur(rng.normal(0, 1, (size, size)).astype(np.float32), 10.0)
    n1 = n1 / (np.abs(n1).max() + 1e-9)
    n2 = _wrap_blur(rng.normal(0, 1, (size, size)).astype(np.float32), 1.0)
    n2 = n2 / (np.abs(n2).max() + 1e-9)
    img = base + 5.0 * n1[..., None] + 2.5 * n2[..., None]
    return _to_png(img)


def tex_granite(size=256):
    rng = np.random.default_rng(303)
    base = np.array([92.0, 92.0, 97.0])
    n1 = _wrap_blur(rng.normal(0, 1, (size, size)).astype(np.float32), 4.0)
    n1 = n1 / (np.abs(n1).max() + 1e-9)
    n2 = _wrap_blur(rng.normal(0, 1, (size, size)).astype(np.float32), 0.8)
    n2 = n2 / (np.abs(n2).max() + 1e-9)
    img = base + 18.0 * n1[..., None] + 22.0 * n2[..., None]
    u = rng.random((size, size))
    img[u < 0.06] = np.array([35.0, 35.0, 38.0])
    img[(u >= 0.06) & (u < 0.09)] = np.array([190.0, 188.0, 185.0])
    img[(u >= 0.09) & (u < 0.12)] = np.array([130.0, 115.0, 110.0])
    img = _wrap_blur(img.astype(np.float32), 0.6)
    return _to_png(img)


def tex_wood(size=256):
    rng = np.random.default_rng(404)
    warp = _wrap_blur(rng.normal(0, 1, (size, size)).astype(np.float32), 16.0)
    warp = warp / (np.abs(warp).max() + 1e-9)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    rings = 10   # integer number of grain bands across the image -> seamless
    phase = TAU * rings * (yy + 6.0 * warp) / size + 0.5 * np.sin(TAU * xx / size)
    g = 0.5 + 0.5 * np.sin(phase)
    g = g ** 2.5
    fib = _wrap_blur(rng.normal(0, 1, (size, size)).astype(np.float32), 0.7)
    fib = np.repeat(fib.mean(axis=1, keepdims=True), size, axis=1) * 0.6 + fib * 0.4
    fib = fib / (np.abs(fib).max() + 1e-9)
    light = np.array([196.0, 140.0, 84.0])
    dark = np.array([140.0, 88.0, 45.0])
    img = light * (1 - g[..., None]) + dark * g[..., None] + 10.0 * fib[..., None]
    return _to_png(img)


TEXTURES = {
    "floor_tiles": tex_floor_tiles,
    "wall_paint": tex_wall_paint,
    "granite": tex_granite,
    "wood": tex_wood,
}

# ----------------------------------------------------------------------------
# main
# ----------------------------------------------------------------------------


def _r4(x):
    return float(round(float(x), 4)) + 0.0


def build(out=DEFAULT_OUT, verbose=False):
    out = Path(out)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    (out / "textures").mkdir(parents=True, exist_ok=True)
    meshes = build_meshes()
    manifest = {}
    total = 0
    for name, (mesh, rgba, cat) in meshes.items():
        data = trimesh.exchange.stl.export_stl(mesh)
        (out / "meshes" / f"{name}.stl").write_bytes(data)
        # bounds of what was written (float32 in the STL)
        tri = np.frombuffer(data[84:], dtype=np.dtype(
            [("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))["v"].reshape(-1, 3)
        b = [[_r4(x) for x in tri.min(axis=0)], [_r4(x) for x in tri.max(axis=0)]]
        ntri = int(len(mesh.faces))
        total += ntri
        manifest[name] = {"file": f"meshes/{name}.stl", "triangles": ntri, "bounds": b,
                          "rgba": [_r4(c) for c in rgba], "category": cat}
        if verbose:
            print(f"{name:24s} {ntri:5d}  {b}")
    for name, fn in TEXTURES.items():
        ok = cv2.imwrite(str(out / "textures" / f"{name}.png"), fn(),
                         [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not ok:
            raise RuntimeError(f"failed to write texture {name}")
    with open(out / "manifest.json", "w") as f:
        json.dump(manifest, f, sort_keys=True, indent=1)
        f.write("\n")
    if verbose:
        print(f"total triangles: {total}")
    return manifest


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default: repo assets/)")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise SystemExit(f"build_assets.py: --out {out} is not a folder; give the folder to write "
                         "meshes/, textures/ and manifest.json into")
    try:  # the folders first, as build() makes them: a path that cannot hold them fails before any work
        for sub in ("meshes", "textures"):
            (out / sub).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SystemExit(f"build_assets.py: cannot make the output folder --out {out} "
                         f"({err.strerror}: {err.filename})") from None
    try:
        build(out, verbose=not args.quiet)
    except OSError as err:
        raise SystemExit(f"build_assets.py: cannot write the assets into --out {out} "
                         f"({err.strerror}: {err.filename})") from None
    except RuntimeError as err:  # cv2.imwrite refused a texture
        raise SystemExit(f"build_assets.py: cannot write the assets into --out {out} ({err})") from None


if __name__ == "__main__":
    main()
