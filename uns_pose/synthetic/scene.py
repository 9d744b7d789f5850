"""Procedural scenes for the sample data: object instances made of parts, materials, backgrounds.

Canonical object frame (every category): x forward (a car's nose, a chair's open side, a mug's
handle), y left, z up, origin at the centre of the instance's bounding box. Units are arbitrary
(a car is about 2 long).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

PATTERNS = ("plain", "stripes", "checker", "noise", "rings")


@dataclass
class Material:
    """Appearance of one part: ``colour * (1 + amplitude * pattern(p))`` under Lambert shading.

    ``direction`` orients stripes; ``center``/``axis`` define rings (distance from the axis line);
    ``frequency`` is in radians per canonical unit.
    """

    color: np.ndarray
    pattern: str = "plain"
    frequency: float = 10.0
    amplitude: float = 0.0
    direction: np.ndarray = None  # type: ignore[assignment]
    center: np.ndarray = None  # type: ignore[assignment]
    axis: np.ndarray = None  # type: ignore[assignment]
    phase: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.color = np.clip(np.asarray(self.color, dtype=np.float64), 0, 1)
        self.direction = np.array([1.0, 0, 0]) if self.direction is None else np.asarray(self.direction, float)
        self.center = np.zeros(3) if self.center is None else np.asarray(self.center, float)
        self.axis = np.array([0, 0, 1.0]) if self.axis is None else np.asarray(self.axis, float)
        self.phase = np.zeros(3) if self.phase is None else np.asarray(self.phase, float)


@dataclass
class Scene:
    """A triangle soup with one material per face.

    Attributes:
        vertices: (V, 3) canonical coordinates.
        faces: (F, 3) vertex indices.
        face_material: (F,) index into ``materials``.
        is_object: (F,) True for faces of the object (they make the mask).
        materials: the materials.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_material: np.ndarray
    is_object: np.ndarray
    materials: list[Material]

    @staticmethod
    def from_parts(parts: list[tuple[trimesh.Trimesh, Material, bool]]) -> "Scene":
        verts, faces, mats, obj, materials = [], [], [], [], []
        offset = 0
        for i, (mesh, material, is_object) in enumerate(parts):
            verts.append(np.asarray(mesh.vertices, dtype=np.float64))
            faces.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
            mats.append(np.full(len(mesh.faces), i))
            obj.append(np.full(len(mesh.faces), is_object))
            materials.append(material)
            offset += len(mesh.vertices)
        return Scene(np.concatenate(verts), np.concatenate(faces), np.concatenate(mats), np.concatenate(obj), materials)


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    import colorsys

    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v))


def _box(extents, center) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def _cylinder(radius, height, center, axis="z", sections=16) -> trimesh.Trimesh:
    rot = {"z": np.eye(4), "y": trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]),
           "x": trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])}[axis]
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections, transform=rot)
    m.apply_translation(center)
    return m


def _prism(bottom_xy: np.ndarray, top_xy: np.ndarray, z0: float, z1: float, width_bottom: float, width_top: float) -> trimesh.Trimesh:
    """Convex tapered block: a trapezoid in x (front/back) and y (width) between heights z0, z1."""
    pts = []
    for (x0, x1), z, w in ((bottom_xy, z0, width_bottom), (top_xy, z1, width_top)):
        for x in (x0, x1):
            for y in (-w / 2, w / 2):
                pts.append([x, y, z])
    return trimesh.convex.convex_hull(np.array(pts))


def _random_material(rng: np.random.Generator, color: np.ndarray, patterns=PATTERNS, amp=(0.1, 0.3), freq=(6, 20)) -> Material:
    return Material(
        color=color,
        pattern=str(rng.choice(patterns)),
        frequency=float(rng.uniform(*freq)),
        amplitude=float(rng.uniform(*amp)),
        direction=rng.normal(size=3),
        phase=rng.uniform(0, 2 * np.pi, 3),
    )


def make_car(rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, Material, bool]]:
    """A car: body, cabin with windows, four wheels, head/tail lights; pickups, spoilers and roof
    boxes change the topology."""
    kind = rng.choice(["sedan", "suv", "pickup", "hatch"])
    length = rng.uniform(1.7, 2.3)
    width = length * rng.uniform(0.40, 0.50)
    wheel_r = length * rng.uniform(0.10, 0.13)
    body_h = length * (rng.uniform(0.22, 0.28) if kind == "suv" else rng.uniform(0.16, 0.21))
    body_z0 = wheel_r * 0.6
    cabin_h = length * rng.uniform(0.14, 0.20)
    body_mat = _random_material(
        rng, _hsv(rng.uniform(), rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9)), ("plain", "noise", "stripes"), (0.05, 0.2), (3, 8)
    )
    body_mat.direction = np.array([1.0, 0, 0.2])
    glass = Material(_hsv(rng.uniform(0.55, 0.65), rng.uniform(0.3, 0.6), rng.uniform(0.15, 0.3)), "noise", 4.0, 0.15)
    tyre = Material(np.array([0.07, 0.07, 0.08]) * rng.uniform(0.8, 1.3), "rings", rng.uniform(25, 40), 1.5)
    parts = [(_box([length, width, body_h], [0, 0, body_z0 + body_h / 2]), body_mat, True)]
    top = body_z0 + body_h
    if kind == "pickup":
        cab = _prism((0.02 * length, 0.42 * length), (0.05 * length, 0.32 * length), top, top + cabin_h, width * 0.95, width * 0.85)
        parts.append((cab, glass, True))
        for y in (-width / 2 + 0.03, width / 2 - 0.03):  # open bed walls
            parts.append((_box([0.45 * length, 0.05, 0.08 * length], [-0.25 * length, y, top + 0.04 * length]), body_mat, True))
        parts.append((_box([0.05, width, 0.08 * length], [-0.47 * length, 0, top + 0.04 * length]), body_mat, True))
    else:
        rear = -0.45 * length if kind in ("suv", "hatch") else -0.30 * length
        front = rng.uniform(0.15, 0.28) * length
        cab = _prism(
            (rear, front),
            (rear + (0.02 if kind != "sedan" else 0.12) * length, front - 0.18 * length),
            top,
            top + cabin_h,
            width * 0.95,
            width * 0.8,
        )
        parts.append((cab, glass, True))
    if kind == "sedan" and rng.uniform() < 0.5:  # spoiler on two posts
        parts.append((_box([0.08 * length, width * 0.9, 0.02 * length], [-0.47 * length, 0, top + 0.06 * length]), body_mat, True))
        for y in (-0.3 * width, 0.3 * width):
            parts.append((_box([0.03 * length, 0.03 * length, 0.05 * length], [-0.47 * length, y, top + 0.03 * length]), body_mat, True))
    if kind == "suv" and rng.uniform() < 0.6:  # roof box
        parts.append(
            (
                _box([0.35 * length, width * 0.5, 0.05 * length], [-0.1 * length, 0, top + cabin_h + 0.025 * length]),
                Material(np.array([0.15, 0.15, 0.15]), "stripes", 30, 0.2),
                True,
            )
        )
    for x in (0.32 * length, -0.32 * length):
        for y in (-width / 2, width / 2):
            wheel = _cylinder(wheel_r, width * 0.18, [x, y, wheel_r], axis="y", sections=16)
            mat = Material(
                tyre.color, "rings", tyre.frequency, tyre.amplitude, center=np.array([x, y, wheel_r]), axis=np.array([0, 1.0, 0])
            )
            parts.append((wheel, mat, True))
    lamp_z = body_z0 + body_h * 0.7
    for y in (-width * 0.32, width * 0.32):
        parts.append(
            (
                _box([0.02 * length, width * 0.2, body_h * 0.25], [length / 2 + 0.005, y, lamp_z]),
                Material(np.array([1.0, 0.95, 0.75])),
                True,
            )
        )
        parts.append(
            (
                _box([0.02 * length, width * 0.22, body_h * 0.2], [-length / 2 - 0.005, y, lamp_z]),
                Material(np.array([0.85, 0.05, 0.05])),
                True,
            )
        )
    parts.append(
        (
            _box([0.02 * length, width * 0.35, body_h * 0.3], [length / 2 + 0.006, 0, body_z0 + body_h * 0.35]),
            Material(np.array([0.2, 0.2, 0.22]), "stripes", 60, 0.5, direction=np.array([0, 0, 1.0])),
            True,
        )
    )
    return parts


def make_chair(rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, Material, bool]]:
    """A chair: seat, legs (four, or an office pedestal with a star base), backrest (solid or
    slatted), optional armrests."""
    seat_w = rng.uniform(0.8, 1.1)
    seat_d = seat_w * rng.uniform(0.85, 1.1)
    seat_h = rng.uniform(0.8, 1.05)
    seat_t = rng.uniform(0.06, 0.12)
    back_h = rng.uniform(0.7, 1.1)
    fabric = _random_material(
        rng, _hsv(rng.uniform(), rng.uniform(0.3, 0.8), rng.uniform(0.4, 0.85)), ("noise", "checker"), (0.1, 0.25), (25, 45)
    )
    wood = Material(
        _hsv(rng.uniform(0.05, 0.11), rng.uniform(0.4, 0.7), rng.uniform(0.3, 0.65)),
        "stripes",
        rng.uniform(30, 60),
        0.25,
        direction=np.array([0.1, 0.2, 1.0]),
    )
    metal = Material(np.array([0.55, 0.57, 0.6]) * rng.uniform(0.6, 1.1), "noise", 15, 0.05)
    office = rng.uniform() < 0.3
    parts = [(_box([seat_d, seat_w, seat_t], [0, 0, seat_h]), fabric, True)]
    leg_mat = metal if office or rng.uniform() < 0.3 else wood
    if office:
        parts.append((_cylinder(0.04, seat_h, [0, 0, seat_h / 2], sections=12), metal, True))
        for k in range(5):
            a = 2 * np.pi * k / 5
            arm = _box([0.45, 0.06, 0.05], [0.225, 0, 0.06])
            arm.apply_transform(trimesh.transformations.rotation_matrix(a, [0, 0, 1]))
            parts.append((arm, metal, True))
    else:
        round_legs = rng.uniform() < 0.5
        r = rng.uniform(0.025, 0.05)
        for x in (seat_d / 2 - r * 1.5, -seat_d / 2 + r * 1.5):
            for y in (seat_w / 2 - r * 1.5, -seat_w / 2 + r * 1.5):
                leg = (
                    _cylinder(r, seat_h, [x, y, seat_h / 2], sections=10)
                    if round_legs
                    else _box([2 * r, 2 * r, seat_h], [x, y, seat_h / 2])
                )
                parts.append((leg, leg_mat, True))
    back_x = -seat_d / 2 + 0.04
    back_z0 = seat_h + seat_t / 2
    if rng.uniform() < 0.55:  # solid back, same fabric as the seat
        parts.append((_box([0.07, seat_w, back_h], [back_x, 0, back_z0 + back_h / 2]), fabric, True))
    else:  # slats + top rail, wood
        n = int(rng.integers(2, 5))
        for y in np.linspace(-seat_w / 2 + 0.05, seat_w / 2 - 0.05, n):
            parts.append((_box([0.05, 0.06, back_h], [back_x, y, back_z0 + back_h / 2]), leg_mat if not office else wood, True))
        parts.append((_box([0.07, seat_w, 0.12], [back_x, 0, back_z0 + back_h - 0.06]), leg_mat if not office else wood, True))
    if rng.uniform() < 0.45:  # armrests
        arm_h = rng.uniform(0.22, 0.32)
        for y in (seat_w / 2 - 0.03, -seat_w / 2 + 0.03):
            parts.append((_box([seat_d * 0.85, 0.07, 0.05], [0.0, y, back_z0 + arm_h]), leg_mat, True))
            parts.append((_box([0.05, 0.05, arm_h], [seat_d * 0.35, y, back_z0 + arm_h / 2]), leg_mat, True))
    return parts


def make_mug(rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, Material, bool]]:
    """A mug: hollow body (rotationally symmetric) and a handle, which alone breaks the symmetry."""
    radius = rng.uniform(0.38, 0.5)
    height = radius * rng.uniform(1.6, 2.4)
    wall = radius * 0.1
    color = _hsv(rng.uniform(), rng.uniform(0.2, 0.9), rng.uniform(0.5, 0.95))
    body_mat = _random_material(rng, color, ("plain", "stripes", "checker", "noise"), (0.15, 0.4), (8, 20))
    body_mat.direction = np.array([0, 0, 1.0])
    body = trimesh.creation.annulus(r_min=radius - wall, r_max=radius, height=height, sections=32)
    body.apply_translation([0, 0, height / 2])
    bottom = _cylinder(radius - wall * 0.5, height * 0.08, [0, 0, height * 0.04], sections=32)
    inner = Material(color * 0.45, "noise", 10, 0.1)
    handle_mat = body_mat if rng.uniform() < 0.6 else Material(_hsv(rng.uniform(), 0.6, 0.7))
    major = height * rng.uniform(0.22, 0.3)
    handle = trimesh.creation.torus(major_radius=major, minor_radius=wall * rng.uniform(0.7, 1.1), major_sections=20, minor_sections=8)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([radius + major * 0.55, 0, height * 0.5])
    parts = [(body, body_mat, True), (bottom, inner, True), (handle, handle_mat, True)]
    if rng.uniform() < 0.3:  # a lid rim changes the outline a little
        parts.append(
            (
                trimesh.creation.annulus(r_min=radius * 0.9, r_max=radius * 1.06, height=height * 0.06, sections=32).apply_translation(
                    [0, 0, height]
                ),
                handle_mat,
                True,
            )
        )
    return parts


def _tube(start, end, radius: float) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=radius, segment=np.array([start, end], float), sections=8)


def make_bicycle(rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, Material, bool]]:
    """A bicycle: two thin wheels and a frame of thin tubes. Thin by design: it fills a few percent
    of a frame it spans (the case the filters' span rule is for), and its two wheels make it
    nearly symmetric under a half turn about up."""
    wheel = rng.uniform(0.3, 0.38)
    base = wheel * rng.uniform(2.9, 3.3)
    tube = wheel * rng.uniform(0.05, 0.07)
    frame_mat = _random_material(rng, _hsv(rng.uniform(), rng.uniform(0.4, 0.9), rng.uniform(0.5, 0.9)), ("plain", "stripes"), (0.1, 0.3),
                                 (6, 12))
    tyre_mat = Material(np.array([0.12, 0.12, 0.13]), "noise", 20, 0.2)
    rear, front = np.array([-base / 2, 0, 0]), np.array([base / 2, 0, 0])
    crank = np.array([-0.05 * base, 0, -0.1 * wheel])
    seat = np.array([-0.2 * base, 0, 1.35 * wheel])
    head = np.array([0.33 * base, 0, 1.45 * wheel])
    parts = []
    for hub in (rear, front):
        tyre = trimesh.creation.torus(major_radius=wheel, minor_radius=wheel * 0.07, major_sections=28, minor_sections=6)
        tyre.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
        tyre.apply_translation(hub)
        parts.append((tyre, tyre_mat, True))
    for start, end in ((rear, crank), (rear, seat), (crank, seat), (crank, head), (seat, head), (head, front)):
        parts.append((_tube(start, end, tube), frame_mat, True))
    bar = head + np.array([0, 0, 0.2 * wheel])
    parts.append((_tube(head, bar, tube), frame_mat, True))
    parts.append((_tube(bar - [0, 0.7 * wheel, 0], bar + [0, 0.7 * wheel, 0], tube), frame_mat, True))
    parts.append((_box([0.5 * wheel, 0.2 * wheel, 0.08 * wheel], seat + [0, 0, 0.1 * wheel]), tyre_mat, True))
    return parts


def make_bottle(rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, Material, bool]]:
    """A bottle: body, shoulder, neck and cap, all surfaces of revolution about up with materials
    that are too (plain, noise, or rings about the axis): the same under any turn about up, the case
    the symmetry estimate must call order infinity. x forward is an arbitrary direction here."""
    radius = rng.uniform(0.2, 0.32)
    body_h = radius * rng.uniform(2.2, 3.4)
    neck_r = radius * rng.uniform(0.3, 0.45)
    shoulder_h = radius * rng.uniform(0.5, 1.0)
    neck_h = radius * rng.uniform(0.6, 1.2)
    glass = Material(_hsv(rng.uniform(), rng.uniform(0.2, 0.8), rng.uniform(0.3, 0.8)), str(rng.choice(["plain", "noise", "rings"])),
                     rng.uniform(8, 20), rng.uniform(0.05, 0.25))
    label = Material(_hsv(rng.uniform(), rng.uniform(0.1, 0.6), rng.uniform(0.6, 0.95)), "rings", rng.uniform(10, 30), 0.0)
    profile = [[0.0, 0.0], [radius, 0.0], [radius, body_h], [neck_r, body_h + shoulder_h], [neck_r, body_h + shoulder_h + neck_h],
               [0.0, body_h + shoulder_h + neck_h]]
    parts = [(trimesh.creation.revolve(np.array(profile), sections=32), glass, True)]
    label_z = body_h * rng.uniform(0.3, 0.5)
    parts.append((_cylinder(radius * 1.01, body_h * rng.uniform(0.25, 0.4), [0, 0, label_z], sections=32), label, True))
    cap_h = neck_h * 0.3
    parts.append((_cylinder(neck_r * 1.15, cap_h, [0, 0, body_h + shoulder_h + neck_h + cap_h / 2], sections=24),
                  Material(_hsv(rng.uniform(), 0.7, 0.6)), True))
    return parts


def make_table(rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, Material, bool]]:
    """A rectangular table: top and four legs placed symmetrically, materials without a direction
    (plain or noise): the same under a half turn about up, the case the symmetry estimate must call
    order 2 (a square top would be 4)."""
    length = rng.uniform(1.4, 2.0)
    width = length * rng.uniform(0.45, 0.7)
    height = rng.uniform(0.7, 0.9)
    thick = rng.uniform(0.04, 0.08)
    top = _random_material(rng, _hsv(rng.uniform(0.03, 0.12), rng.uniform(0.3, 0.7), rng.uniform(0.35, 0.8)), ("plain", "noise"),
                           (0.05, 0.2), (15, 30))
    leg_mat = top if rng.uniform() < 0.5 else Material(np.array([0.2, 0.2, 0.22]) * rng.uniform(0.8, 2.5), "noise", 15, 0.05)
    parts = [(_box([length, width, thick], [0, 0, height - thick / 2]), top, True)]
    r = rng.uniform(0.03, 0.06)
    inset = rng.uniform(0.03, 0.12)
    round_legs = rng.uniform() < 0.5
    for x in (length / 2 - inset - r, -length / 2 + inset + r):
        for y in (width / 2 - inset - r, -width / 2 + inset + r):
            leg = _cylinder(r, height - thick, [x, y, (height - thick) / 2], sections=10) if round_legs \
                else _box([2 * r, 2 * r, height - thick], [x, y, (height - thick) / 2])
            parts.append((leg, leg_mat, True))
    return parts


CATEGORIES = {"car": make_car, "chair": make_chair, "mug": make_mug, "bicycle": make_bicycle, "bottle": make_bottle, "table": make_table}
"""Every category the generator draws: the sample's car, chair and mug; a thin bicycle; and two
symmetric ones (a bottle, any turn about up; a rectangular table, a half turn) for the symmetry
estimate."""


def make_instance(category: str, rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, Material, bool]]:
    """Parts of one instance, centred on its bounding box (canonical frame)."""
    parts = CATEGORIES[category](rng)
    lo = np.min([p[0].bounds[0] for p in parts], axis=0)
    hi = np.max([p[0].bounds[1] for p in parts], axis=0)
    center = (lo + hi) / 2
    for mesh, material, _ in parts:
        mesh.apply_translation(-center)
        material.center = material.center - center
    return parts


def make_background(
    rng: np.random.Generator, diameter: float, floor_z: float, *, distractors: int = 6, keep_clear: float = 2.5
) -> list[tuple[trimesh.Trimesh, Material, bool]]:
    """Floor, a surrounding wall and distractor objects (``keep_clear`` diameters away from the
    object so that a video's orbit never passes through them)."""
    size = 14 * diameter
    floor = trimesh.creation.box(extents=[size, size, 0.01 * diameter])
    floor = floor.subdivide().subdivide().subdivide()
    floor.apply_translation([0, 0, floor_z - 0.006 * diameter])
    floor_mat = _random_material(
        rng,
        _hsv(rng.uniform(), rng.uniform(0.0, 0.5), rng.uniform(0.3, 0.8)),
        ("checker", "noise", "stripes"),
        (0.2, 0.5),
        (2 / diameter, 6 / diameter),
    )
    wall = trimesh.creation.annulus(r_min=7 * diameter, r_max=7.2 * diameter, height=8 * diameter, sections=48)
    wall = wall.subdivide()
    wall.apply_translation([0, 0, floor_z + 4 * diameter - 0.5 * diameter])
    wall_mat = _random_material(
        rng,
        _hsv(rng.uniform(), rng.uniform(0.0, 0.4), rng.uniform(0.5, 0.9)),
        ("noise", "stripes", "checker"),
        (0.15, 0.4),
        (1 / diameter, 3 / diameter),
    )
    parts = [(floor, floor_mat, False), (wall, wall_mat, False)]
    for _ in range(distractors):
        r = diameter * rng.uniform(keep_clear, 5.5)
        a = rng.uniform(0, 2 * np.pi)
        s = diameter * rng.uniform(0.2, 0.8)
        h = diameter * rng.uniform(0.2, 1.5)
        center = [r * np.cos(a), r * np.sin(a), floor_z + h / 2]
        mesh = _box([s, s * rng.uniform(0.5, 1.5), h], center) if rng.uniform() < 0.5 else _cylinder(s / 2, h, center, sections=16)
        mesh.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(0, np.pi), [0, 0, 1], center))
        parts.append(
            (
                mesh,
                _random_material(
                    rng,
                    _hsv(rng.uniform(), rng.uniform(0.2, 0.9), rng.uniform(0.3, 0.9)),
                    PATTERNS,
                    (0.2, 0.5),
                    (4 / diameter, 15 / diameter),
                ),
                False,
            )
        )
    return parts
