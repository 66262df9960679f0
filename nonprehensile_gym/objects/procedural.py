"""Parametric object families: the generator of the ``procedural44`` object set.

Each benchmark category is a family of watertight solids built by constructive solid
geometry (manifold3d guarantees a manifold result for every boolean): lathed profiles for
bottles, cans, cups and pots; hollow vessels with open interiors and real handles; a brick
with studs and an open underside; a headphone with band and ear cups; a tape roll with its
hole; bevelled boxes. An *instance* is one parameter draw from its family's distribution,
so an unseen instance is really unseen.

Instances are drawn from ``numpy.random.default_rng([seed, crc32(category), index])``: the
same (seed, category, index) always gives the same mesh, independently of which other
objects are generated. Shapes are designed in centimetres with z up (the object's natural
upright pose); the object library later rescales every mesh uniformly so that its longest
side is 10 cm.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import trimesh

SEGMENTS = 40
"""Facets around a lathed profile: smooth enough to look round, few enough to stay light."""


# --------------------------------------------------------------------------- primitives
def _lathe(profile: list[tuple[float, float]], segments: int = SEGMENTS) -> mf.Manifold:
    """Solid of revolution about z of a closed (r, z) polygon with r >= 0, cm."""
    pts = np.asarray(profile, dtype=np.float64)
    if _signed_area(pts) < 0:  # manifold needs counter-clockwise outlines
        pts = pts[::-1]
    return mf.CrossSection([pts]).revolve(circular_segments=segments)


def _signed_area(pts: np.ndarray) -> float:
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _solid_profile(radius: Callable[[np.ndarray], np.ndarray], height: float, n: int = 24):
    """Closed lathe profile under the curve r(z), z in [0, height], cm."""
    z = np.linspace(0.0, height, n)
    r = np.maximum(radius(z), 1e-3)
    return [(0.0, 0.0), *zip(r.tolist(), z.tolist()), (0.0, height)]


def _vessel(
    radius: Callable[[np.ndarray], np.ndarray], height: float, wall: float, base: float
) -> tuple[mf.Manifold, mf.Manifold]:
    """An open-topped vessel with outer radius r(z): returns (outer solid, inner cavity).

    The caller may add handles or spouts to the outer solid before subtracting the cavity,
    so that nothing it adds pokes into the interior.
    """
    outer = _lathe(_solid_profile(radius, height))
    z = np.linspace(base, height, 20)
    r_in = np.maximum(radius(z) - wall, 0.2)
    cavity_profile = [(0.0, base), *zip(r_in.tolist(), z.tolist())]
    cavity_profile += [(float(r_in[-1]), height + 1.0), (0.0, height + 1.0)]
    return outer, _lathe(cavity_profile)


def _torus_arc(major: float, minor: float, degrees: float = 360.0) -> mf.Manifold:
    """A torus (or an arc of one) about z with centre-line radius ``major``, cm."""
    ring = mf.CrossSection.circle(minor, 16).translate([major, 0.0])
    return ring.revolve(circular_segments=SEGMENTS, revolve_degrees=degrees)


def _rounded_box(size: tuple[float, float, float], radius: float, segments: int = 12):
    """Box of extents ``size`` centred at the origin with edges rounded by ``radius``, cm."""
    half = np.asarray(size) / 2.0 - radius
    corner = mf.Manifold.sphere(radius, segments)
    corners = [
        corner.translate([sx * half[0], sy * half[1], sz * half[2]])
        for sx in (-1, 1)
        for sy in (-1, 1)
        for sz in (-1, 1)
    ]
    return mf.Manifold.batch_hull(corners)


def _cylinder(radius: float, height: float, segments: int = SEGMENTS) -> mf.Manifold:
    """Cylinder along z from z=0 to z=height, cm."""
    return mf.Manifold.cylinder(height, radius, radius, segments)


def _handle(cup_radius: float, z_mid: float, span: float, reach: float, thickness: float):
    """A D-shaped mug handle on the +x side: a torus ring squashed to span x reach, cm.

    Its inner half overlaps the vessel wall; the caller unites it with the outer solid and
    subtracts the cavity, so it joins the wall cleanly.
    """
    ring = _torus_arc(1.0, thickness / (span / 2.0)).rotate([90.0, 0.0, 0.0])
    ring = ring.scale([reach, span / 2.0, span / 2.0])  # y of the ring is the cup's radial
    return ring.translate([cup_radius, 0.0, z_mid])


# --------------------------------------------------------------------------- families
def bottle(rng: np.random.Generator) -> mf.Manifold:
    r, h = rng.uniform(2.5, 4.0), rng.uniform(12.0, 20.0)
    shoulder, neck_r, neck_h = rng.uniform(2.0, 4.5), rng.uniform(0.8, 1.4), rng.uniform(1.5, 3.5)
    cap_r, cap_h = neck_r * rng.uniform(1.1, 1.3), rng.uniform(1.0, 2.2)
    top = h + shoulder + neck_h
    profile = [
        (0.0, 0.0), (r - 0.4, 0.0), (r, 0.4), (r, h),
        (0.5 * (r + neck_r), h + 0.6 * shoulder), (neck_r, h + shoulder),
        (neck_r, top), (cap_r, top), (cap_r, top + cap_h), (0.0, top + cap_h),
    ]  # fmt: skip
    return _lathe(profile)


def bowl(rng: np.random.Generator) -> mf.Manifold:
    rim, depth = rng.uniform(6.0, 9.0), rng.uniform(3.0, 5.0)
    foot = rng.uniform(0.4, 0.6) * rim
    power = rng.uniform(0.4, 0.7)

    def radius(z):
        return foot + (rim - foot) * np.clip(z / depth, 0.0, 1.0) ** power

    outer, cavity = _vessel(radius, depth, wall=rng.uniform(0.35, 0.6), base=0.5)
    return outer - cavity


def camera(rng: np.random.Generator) -> mf.Manifold:
    w, d, h = rng.uniform(10.0, 13.0), rng.uniform(3.5, 5.0), rng.uniform(6.0, 8.0)
    body = _rounded_box((w, d, h), radius=rng.uniform(0.6, 1.2))
    lens_r, lens_l = rng.uniform(1.8, 2.6), rng.uniform(2.0, 4.5)
    lens = _cylinder(lens_r, lens_l + d / 2).rotate([90.0, 0.0, 0.0])
    lens = lens.translate([rng.uniform(-0.15, 0.15) * w, 0.0, -0.05 * h])
    finder = _rounded_box((w * 0.3, d * 0.7, 1.6), 0.4).translate([0.0, 0.0, h / 2])
    button = _cylinder(0.5, 0.6 + h / 2).translate([0.35 * w, 0.0, 0.0])
    return body + lens + finder + button


def can(rng: np.random.Generator) -> mf.Manifold:
    r, h, lip = rng.uniform(3.0, 4.2), rng.uniform(7.0, 12.0), rng.uniform(0.2, 0.4)
    profile = [
        (0.0, 0.0), (r - lip, 0.0), (r, lip), (r - 0.1, 2 * lip), (r, 3 * lip),
        (r, h - 3 * lip), (r - 0.1, h - 2 * lip), (r, h - lip), (r - lip, h), (0.0, h),
    ]  # fmt: skip
    return _lathe(profile)


def canister(rng: np.random.Generator) -> mf.Manifold:
    r, h = rng.uniform(4.0, 6.0), rng.uniform(9.0, 15.0)
    lid_h = rng.uniform(1.5, 2.8)
    body = _lathe([(0.0, 0.0), (r - 0.3, 0.0), (r, 0.3), (r, h), (0.0, h)])
    lid = _lathe([(0.0, 0.0), (r + 0.25, 0.0), (r + 0.25, lid_h - 0.4), (r - 0.15, lid_h), (0.0, lid_h)])
    return body + lid.translate([0.0, 0.0, h - 0.8])


def cup(rng: np.random.Generator) -> mf.Manifold:
    r0, r1, h = rng.uniform(2.4, 3.2), rng.uniform(3.5, 4.6), rng.uniform(8.0, 11.5)
    bulge = rng.uniform(-0.3, 0.5)

    def radius(z):
        s = z / h
        return r0 + (r1 - r0) * s + bulge * np.sin(np.pi * s)

    outer, cavity = _vessel(radius, h, wall=rng.uniform(0.25, 0.45), base=rng.uniform(0.4, 0.8))
    return outer - cavity


def flashlight(rng: np.random.Generator) -> mf.Manifold:
    r, length = rng.uniform(1.2, 1.8), rng.uniform(12.0, 18.0)
    head_r, head_l = r * rng.uniform(1.3, 1.7), rng.uniform(3.0, 5.0)
    neck = rng.uniform(1.0, 2.5)
    profile = [
        (0.0, 0.0), (r - 0.2, 0.0), (r, 0.2), (r, length),
        (head_r, length + neck), (head_r, length + neck + head_l), (0.0, length + neck + head_l),
    ]  # fmt: skip
    switch = _rounded_box((0.8, 1.4, 2.0), 0.3).translate([r, 0.0, 0.6 * length])
    return _lathe(profile) + switch


def hand_bell(rng: np.random.Generator) -> mf.Manifold:
    rim, h = rng.uniform(3.5, 5.0), rng.uniform(4.5, 6.5)
    top = rim * rng.uniform(0.35, 0.55)
    flare = rng.uniform(1.5, 3.0)

    def radius(z):  # a bell flares toward its mouth at z = h (the vessel is flipped below)
        s = z / h
        return top + (rim - top) * s**flare

    outer, cavity = _vessel(radius, h, wall=rng.uniform(0.3, 0.5), base=0.6)
    bell = (outer - cavity).mirror([0.0, 0.0, 1.0]).translate([0.0, 0.0, h])
    grip_l, grip_r = rng.uniform(4.0, 7.0), rng.uniform(0.6, 1.0)
    grip = _lathe(
        [(0.0, 0.0), (grip_r, 0.0), (grip_r * 0.8, grip_l * 0.5), (grip_r * 1.2, grip_l), (0.0, grip_l)]
    )
    knob = mf.Manifold.sphere(grip_r * 1.5, 20).translate([0.0, 0.0, grip_l])
    return bell + (grip + knob).translate([0.0, 0.0, h - 0.3])


def headphone(rng: np.random.Generator) -> mf.Manifold:
    band_r, band_t = rng.uniform(7.0, 9.0), rng.uniform(0.6, 0.9)
    cup_r, cup_t = rng.uniform(2.6, 3.6), rng.uniform(1.6, 2.6)
    band = _torus_arc(band_r, band_t, 180.0).rotate([90.0, 0.0, 0.0])  # arch in the x-z plane
    cups = []
    for side in (-1.0, 1.0):
        ear = _cylinder(cup_r, cup_t).rotate([0.0, 90.0, 0.0]).translate([-cup_t / 2, 0.0, 0.0])
        cushion = _torus_arc(cup_r * 0.75, cup_t * 0.3).rotate([0.0, 90.0, 0.0])
        ear = ear + cushion.translate([-side * cup_t / 2, 0.0, 0.0])
        cups.append(ear.translate([side * band_r, 0.0, -cup_r * 0.6]))
    return band + cups[0] + cups[1]


def lego_block(rng: np.random.Generator) -> mf.Manifold:
    nx, ny = [(2, 2), (2, 3), (2, 4), (1, 4), (1, 3)][rng.integers(5)]
    pitch, wall, height = 0.8, 0.12, [0.96, 0.96, 0.32 * 2][rng.integers(3)]
    w, d = nx * pitch, ny * pitch
    shell = mf.Manifold.cube([w, d, height]).translate([-w / 2, -d / 2, 0.0])
    hollow = mf.Manifold.cube([w - 2 * wall, d - 2 * wall, height - 0.1])
    brick = shell - hollow.translate([-w / 2 + wall, -d / 2 + wall, -0.001])
    for i in range(nx):
        for j in range(ny):
            stud = _cylinder(0.24, 0.17, 24).translate(
                [(i + 0.5) * pitch - w / 2, (j + 0.5) * pitch - d / 2, height]
            )
            brick = brick + stud
    if nx == 2:  # the underside tubes that grip the studs of the brick below
        for j in range(ny - 1):
            tube = _cylinder(0.3255, height - 0.1, 24) - _cylinder(0.24, height, 24).translate([0, 0, -0.05])
            brick = brick + tube.translate([0.0, (j + 1) * pitch - d / 2, 0.0])
    return brick


def mug(rng: np.random.Generator) -> mf.Manifold:
    r, h = rng.uniform(3.5, 4.5), rng.uniform(8.0, 10.5)
    taper = rng.uniform(-0.4, 0.3)
    outer, cavity = _vessel(lambda z: r + taper * z / h, h, wall=rng.uniform(0.3, 0.5), base=0.6)
    span = h * rng.uniform(0.5, 0.7)
    handle = _handle(r, h * rng.uniform(0.45, 0.55), span, rng.uniform(2.2, 3.2), rng.uniform(0.45, 0.7))
    return (outer + handle) - cavity


def pencil_case(rng: np.random.Generator) -> mf.Manifold:
    length, w, h = rng.uniform(18.0, 22.0), rng.uniform(5.0, 7.5), rng.uniform(3.0, 5.0)
    if rng.uniform() < 0.5:  # a soft zip case: a rounded box with a zipper ridge
        body = _rounded_box((length, w, h), radius=rng.uniform(1.0, min(w, h) / 2 - 0.1))
        ridge = _rounded_box((length * 0.85, 0.5, 0.6), 0.2).translate([0.0, 0.0, h / 2 - 0.1])
        return body + ridge
    # a tin: a box with a lid that overhangs a little
    body = _rounded_box((length, w, h * 0.7), radius=0.4).translate([0.0, 0.0, -h * 0.15])
    lid = _rounded_box((length + 0.3, w + 0.3, h * 0.35), radius=0.4).translate([0.0, 0.0, h * 0.3])
    return body + lid


def pill_bottle(rng: np.random.Generator) -> mf.Manifold:
    r, h = rng.uniform(1.8, 2.8), rng.uniform(5.0, 8.5)
    cap_r, cap_h = r * rng.uniform(1.04, 1.12), rng.uniform(1.3, 2.2)
    body = _lathe([(0.0, 0.0), (r - 0.2, 0.0), (r, 0.2), (r, h), (0.0, h)])
    cap = _lathe([(0.0, 0.0), (cap_r, 0.0), (cap_r, cap_h - 0.25), (cap_r - 0.25, cap_h), (0.0, cap_h)])
    ridges = [
        _rounded_box((0.3, 0.25, cap_h * 0.7), 0.1)
        .translate([cap_r, 0.0, cap_h * 0.45])
        .rotate([0.0, 0.0, 360.0 * k / 16])
        for k in range(16)
    ]
    return body + (cap + mf.Manifold.batch_boolean(ridges, mf.OpType.Add)).translate([0, 0, h - 0.3])


def pitcher(rng: np.random.Generator) -> mf.Manifold:
    r0, r_mid, r1, h = rng.uniform(3.0, 4.0), rng.uniform(4.0, 5.0), rng.uniform(3.0, 4.2), rng.uniform(11.0, 15.0)

    def radius(z):
        s = z / h
        return r0 + (r1 - r0) * s + (r_mid - 0.5 * (r0 + r1)) * np.sin(np.pi * s)

    wall = rng.uniform(0.3, 0.45)
    outer, cavity = _vessel(radius, h, wall=wall, base=0.6)
    handle = _handle(float(radius(np.array(0.5 * h))), 0.55 * h, 0.6 * h, rng.uniform(2.5, 3.5), 0.6)
    lip = r1 + rng.uniform(1.2, 2.0)
    spout = mf.Manifold.hull_points(
        [(-r1 + 1.0, -1.4, h - 3.0), (-r1 + 1.0, 1.4, h - 3.0), (-lip, 0.0, h + 0.3),
         (-r1 + 1.0, -1.8, h), (-r1 + 1.0, 1.8, h), (-r1, 0.0, h - 4.0)]
    )  # fmt: skip
    channel = mf.Manifold.hull_points(
        [(-r1 + 1.5, -1.4 + wall, h - 2.5), (-r1 + 1.5, 1.4 - wall, h - 2.5),
         (-lip + 0.6, 0.0, h + 0.3), (-r1 + 1.5, -1.8 + wall, h + 1.0), (-r1 + 1.5, 1.8 - wall, h + 1.0),
         (-lip + 0.6, 0.0, h + 1.0)]
    )  # fmt: skip
    return (outer + handle + spout) - cavity - channel


def plant_container(rng: np.random.Generator) -> mf.Manifold:
    r0, r1, h = rng.uniform(2.8, 4.0), rng.uniform(4.5, 5.8), rng.uniform(6.5, 10.0)
    rim_h, rim_t = rng.uniform(0.8, 1.6), rng.uniform(0.3, 0.6)

    def radius(z):
        base = r0 + (r1 - r0) * z / h
        return base + rim_t * (z > h - rim_h)

    outer, cavity = _vessel(radius, h, wall=rng.uniform(0.35, 0.6), base=rng.uniform(0.6, 1.0))
    return outer - cavity


def rubiks_cube(rng: np.random.Generator) -> mf.Manifold:
    side = 5.7
    gap, bevel = rng.uniform(0.06, 0.14), rng.uniform(0.2, 0.45)
    cubelet = _rounded_box((side / 3 - gap,) * 3, bevel, segments=8)
    cubelets = [
        cubelet.translate([i * side / 3, j * side / 3, k * side / 3])
        for i in (-1, 0, 1)
        for j in (-1, 0, 1)
        for k in (-1, 0, 1)
    ]
    core = mf.Manifold.cube([side - 0.5] * 3, center=True)
    return mf.Manifold.batch_boolean([core, *cubelets], mf.OpType.Add)


def salt_shaker(rng: np.random.Generator) -> mf.Manifold:
    r, h = rng.uniform(1.8, 2.8), rng.uniform(6.0, 10.0)
    waist = r * rng.uniform(0.7, 0.95)
    cap_h = rng.uniform(1.2, 2.2)

    def radius(z):
        s = z / h
        return r - (r - waist) * np.sin(np.pi * s) ** 2

    body = _lathe(_solid_profile(radius, h))
    z = np.linspace(0.0, np.pi / 2, 10)
    dome = [(0.0, 0.0), *zip((r * 1.02 * np.cos(z)).tolist(), (cap_h * np.sin(z)).tolist())]
    return body + _lathe(dome).translate([0.0, 0.0, h - 0.2])


def teapot(rng: np.random.Generator) -> mf.Manifold:
    r, h = rng.uniform(5.0, 6.5), rng.uniform(6.5, 9.0)
    z = np.linspace(-np.pi / 2, np.pi / 2, 24)
    flat = rng.uniform(0.6, 0.8)
    belly = [(0.0, 0.0), *zip((r * np.maximum(np.cos(z), 0.08 / flat) * flat + r * (1 - flat) * np.cos(z)).tolist(),
                               (h / 2 * (1 + np.sin(z))).tolist())]  # fmt: skip
    body = _lathe(belly)
    lid = _lathe([(0.0, 0.0), (r * 0.45, 0.0), (r * 0.4, 0.5), (0.5, 0.9), (0.6, 1.6), (0.0, 1.8)])
    spout = mf.Manifold.cylinder(rng.uniform(5.0, 7.0), 1.1, 0.55, 24).rotate([0.0, -55.0, 0.0])
    spout = spout.translate([-r * 0.7, 0.0, h * 0.3])
    handle = _handle(r * 0.85, h * 0.55, h * 0.65, rng.uniform(2.5, 3.5), 0.55)
    return body + lid.translate([0.0, 0.0, h - 0.3]) + spout + handle


def lunch_bag(rng: np.random.Generator) -> mf.Manifold:
    w, d, h = rng.uniform(18.0, 24.0), rng.uniform(10.0, 14.0), rng.uniform(16.0, 22.0)
    bottom = _rounded_box((w, d, 1.0), 0.45).translate([0.0, 0.0, 0.5])
    top = _rounded_box((w * rng.uniform(0.85, 1.0), d * rng.uniform(0.3, 0.6), 1.0), 0.45)
    bag = mf.Manifold.batch_hull([bottom, top.translate([0.0, 0.0, h - 0.5])])
    strap = _torus_arc(rng.uniform(3.0, 5.0), 0.45, 180.0).rotate([90.0, 0.0, 0.0])
    return bag + strap.translate([0.0, 0.0, h - 0.6])


def marker(rng: np.random.Generator) -> mf.Manifold:
    r, length = rng.uniform(0.75, 1.05), rng.uniform(11.0, 14.0)
    cap_l, tip_l = rng.uniform(3.5, 5.0), rng.uniform(0.8, 1.5)
    profile = [
        (0.0, 0.0), (r * 0.9, 0.0), (r, 0.3), (r, length - cap_l),
        (r * 1.08, length - cap_l), (r * 1.08, length - 0.3), (r * 0.9, length), (0.0, length),
    ]  # fmt: skip
    clip = _rounded_box((0.35, 0.6, cap_l * 0.8), 0.15).translate([r * 1.2, 0.0, length - cap_l * 0.5])
    tip = mf.Manifold.cylinder(tip_l, r * 0.4, r * 0.15, 20).mirror([0.0, 0.0, 1.0])
    return _lathe(profile) + clip + tip


def tape(rng: np.random.Generator) -> mf.Manifold:
    r_in, thickness, w = rng.uniform(3.5, 4.5), rng.uniform(1.0, 2.5), rng.uniform(2.0, 5.0)
    ring = [(r_in, 0.0), (r_in + thickness, 0.0), (r_in + thickness, w), (r_in, w)]
    return _lathe(ring, segments=48)


def lens(rng: np.random.Generator) -> mf.Manifold:
    r, length = rng.uniform(3.0, 4.0), rng.uniform(4.0, 8.0)
    n_ridges = int(rng.integers(6, 12))
    z = np.linspace(0.0, length, 2 * n_ridges + 1)
    grip = [(r - 0.2 * (k % 2), float(zk)) for k, zk in enumerate(z)]
    outer = _lathe([(0.0, 0.0), *grip, (r * 1.05, length), (r * 1.05, length + 0.8), (0.0, length + 0.8)])
    recess_depth = rng.uniform(0.8, 2.0)
    recess = _cylinder(r * 0.8, recess_depth + 1.0).translate([0.0, 0.0, length + 0.8 - recess_depth])
    mount = _cylinder(r * 0.85, 0.6).translate([0.0, 0.0, -0.6])
    return outer - recess + mount


def cube(rng: np.random.Generator) -> mf.Manifold:
    """The HACMan cube task's object: a cube with slightly rounded edges (no random draw)."""
    return _rounded_box((5.0, 5.0, 5.0), radius=0.25, segments=8)


# --------------------------------------------------------------------------- the benchmark
FAMILIES: dict[str, Callable[[np.random.Generator], mf.Manifold]] = {
    f.__name__: f
    for f in (
        bottle, bowl, camera, can, canister, cup, flashlight, hand_bell, headphone, lego_block,
        mug, pencil_case, pill_bottle, pitcher, plant_container, rubiks_cube, salt_shaker, teapot,
        lunch_bag, marker, tape, lens, cube,
    )
}  # fmt: skip
"""Category name -> parametric family (a function of a seeded generator)."""


BENCHMARK_COUNTS: dict[str, dict[str, int]] = {
    "train": {
        "bottle": 2, "bowl": 1, "camera": 1, "can": 2, "canister": 1, "cup": 5, "flashlight": 1,
        "hand_bell": 1, "headphone": 1, "lego_block": 1, "mug": 4, "pencil_case": 2,
        "pill_bottle": 2, "pitcher": 2, "plant_container": 2, "rubiks_cube": 1,
        "salt_shaker": 2, "teapot": 1,
    },
    "unseen_instance": {
        "plant_container": 1, "pill_bottle": 1, "canister": 1, "can": 1, "bottle": 1,
        "pencil_case": 1, "salt_shaker": 1,
    },
    "unseen_category": {"lunch_bag": 2, "marker": 1, "tape": 1, "lens": 1},
}  # fmt: skip
"""Objects per split and category: the HACMan 44-object benchmark's structure (32/7/5)."""

POOL_OFFSET = 1000
"""Instance indices of the extra training pool start here, far from the benchmark's."""


@dataclass(frozen=True)
class ProceduralSpec:
    """One procedural object: its family, its instance index and its benchmark split."""

    name: str
    category: str
    split: str
    index: int


CUBE_SPECS = [ProceduralSpec("cube", "cube", "train", 0)]
"""The one-object ``cube`` set of HACMan's cube tasks."""

def benchmark_specs() -> list[ProceduralSpec]:
    """The 44 objects of ``procedural44``. Instances of a category are numbered across
    splits (train first), so ``can_02`` is the unseen instance after train's ``can_00/01``."""
    specs, next_index = [], dict.fromkeys(FAMILIES, 0)
    for split, counts in BENCHMARK_COUNTS.items():
        for category, count in counts.items():
            for _ in range(count):
                i = next_index[category]
                specs.append(ProceduralSpec(f"{category}_{i:02d}", category, split, i))
                next_index[category] += 1
    return specs


def pool_specs(per_category: int, categories: list[str] | None = None) -> list[ProceduralSpec]:
    """Extra training instances (never in the benchmark): ``per_category`` per category."""
    chosen = categories or [c for c in BENCHMARK_COUNTS["train"]]
    unknown = sorted(set(chosen) - set(FAMILIES))
    if unknown:
        raise ValueError(f"categories: unknown {unknown}; valid: {sorted(FAMILIES)}")
    return [
        ProceduralSpec(f"{c}_pool_{k:03d}", c, "train", POOL_OFFSET + k)
        for c in chosen
        for k in range(per_category)
    ]


def generate_mesh(category: str, index: int, seed: int) -> trimesh.Trimesh:
    """The watertight mesh of one instance, in the family's design units (cm), z up.

    Raises:
        ValueError: ``category`` is not a family (the message lists the valid ones).
    """
    if category not in FAMILIES:
        raise ValueError(f"category: unknown {category!r}; valid: {sorted(FAMILIES)}")
    rng = np.random.default_rng([seed, zlib.crc32(category.encode()), index])
    solid = FAMILIES[category](rng)
    if solid.status() != mf.Error.NoError:
        raise RuntimeError(f"{category}#{index}: manifold construction failed: {solid.status()}")
    m = solid.to_mesh()
    mesh = trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts), process=True)
    if not mesh.is_watertight or mesh.volume <= 0:
        raise RuntimeError(f"{category}#{index}: generated mesh is not a closed solid")
    return mesh
