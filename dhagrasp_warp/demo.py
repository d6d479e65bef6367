"""A procedural, part-segmented demo set of the paper's nine categories (DualHands-Sem's).

Each object is a union of closed, convex primitives (cylinders, capsules, boxes, convex hulls,
solids of revolution), each primitive labelled with its part; so each connected component is
convex, the union is watertight (every edge has two faces) and winding-number inside tests see
the union. Parameters are drawn from ``numpy.random.default_rng([seed, category, variant])``:
the same seed gives identical meshes. The physical size (largest extent) is 10-30 cm.

Objects follow DexGraspNet's convention: vertices are normalised (bounding-box centre at the
origin, radius 1/1.03) and ``ObjectMesh.scale`` gives the physical size (``vertices * scale``
in metres). Canonical orientation: z up (long axis along z, except the pistol's barrel along x
and the headphones' band spanning x), and the natural bilateral symmetry plane is the axis plane
whose normal is ``SYMMETRY_AXIS[category]`` (0: x = 0, 1: y = 0), exact by construction, so
SymOpt's mirror-plane test (reflect across x, y, z; smallest Chamfer distance) finds it.
"""

from __future__ import annotations

import os

import numpy as np

from .objects import ObjectMesh, check_mesh, normalized, write_object

CATEGORIES = ("bottle", "pistol", "flashlight", "hammer", "headphones", "lightbulb", "lock",
              "knife", "USBstick")
PARTS = {
    "bottle": ("body", "lid"),
    "pistol": ("grip", "barrel", "trigger"),
    "flashlight": ("head", "body"),
    "hammer": ("head", "handle"),
    "headphones": ("headband", "left_cup", "right_cup"),
    "lightbulb": ("bulb", "base"),
    "lock": ("shackle", "body"),
    "knife": ("blade", "handle"),
    "USBstick": ("connector", "body"),
}
SYMMETRY_AXIS = {"bottle": 0, "pistol": 1, "flashlight": 0, "hammer": 1, "headphones": 0,
                 "lightbulb": 0, "lock": 0, "knife": 1, "USBstick": 0}
"""Normal axis of each category's bilateral symmetry plane (0: x = 0, 1: y = 0)."""

_SECTIONS = 32  # a multiple of 4 keeps round primitives symmetric under x and y reflections


# --- convex primitives (trimesh), in metres --------------------------------------------------

def _rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _place(mesh, rotation, centre):
    """Rotate a mesh about the centre of its bounding box, then move that centre to ``centre``
    (never trusting a primitive's own origin: trimesh once moved the Capsule origin)."""
    vertices = mesh.vertices - mesh.bounds.mean(axis=0)
    mesh.vertices = vertices @ np.asarray(rotation).T + np.asarray(centre)
    return mesh


def _box(extents, centre, rotation=None):
    import trimesh

    rotation = np.eye(3) if rotation is None else rotation
    return _place(trimesh.creation.box(extents=extents), rotation, centre)


def _cylinder(radius, length, centre, axis=2):
    """A cylinder along a coordinate axis (0: x, 2: z)."""
    import trimesh

    rotation = _rot_y(np.pi / 2) if axis == 0 else np.eye(3)
    mesh = trimesh.creation.cylinder(radius=radius, height=length, sections=_SECTIONS)
    return _place(mesh, rotation, centre)


def _capsule_xz(p0, p1, radius):
    """A capsule from p0 to p1 (both in the y = 0 plane), turned about y only so it stays
    symmetric under y -> -y."""
    import trimesh

    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    mesh = trimesh.creation.capsule(height=np.linalg.norm(d), radius=radius,
                                    count=[_SECTIONS // 2, _SECTIONS // 4])
    return _place(mesh, _rot_y(np.arctan2(d[0], d[2])), 0.5 * (p0 + p1))


def _revolve(profile):
    """A solid of revolution about z from (radius, z) pairs running from the axis to the axis;
    convex when the radius is a concave function of z."""
    import trimesh

    return trimesh.creation.revolve(np.asarray(profile, float), sections=_SECTIONS)


def _hull(points):
    import trimesh

    return trimesh.convex.convex_hull(np.asarray(points, float))


def _ring(radius, z):
    t = 2.0 * np.pi * np.arange(_SECTIONS) / _SECTIONS
    return np.stack([radius * np.cos(t), radius * np.sin(t), np.full_like(t, z)], axis=1)


def _mirrored(meshes, axis):
    """The meshes plus their reflections across the plane normal to ``axis`` (faces reversed
    to keep outward winding): exact bilateral symmetry."""
    out = list(meshes)
    for mesh in meshes:
        copy = mesh.copy()
        copy.vertices[:, axis] *= -1.0
        copy.faces = copy.faces[:, ::-1]
        out.append(copy)
    return out


def _arc_capsules(radius, z_centre, angle0, n, tube):
    """Capsules along the arc (radius cos t, 0, z_centre + radius sin t), t from angle0 to 90
    degrees (the x > 0 half of a band in the xz plane)."""
    t = np.linspace(angle0, np.pi / 2, n + 1)
    points = np.stack([radius * np.cos(t), np.zeros_like(t), z_centre + radius * np.sin(t)], 1)
    return [_capsule_xz(points[i], points[i + 1], tube) for i in range(n)]


# --- categories: rng -> {part: [meshes]}, metres ---------------------------------------------

def _bottle(rng):
    r, h = rng.uniform(0.030, 0.045), rng.uniform(0.15, 0.22)
    shoulder, neck_r = rng.uniform(0.15, 0.30) * h, rng.uniform(0.35, 0.5) * r
    lid_r, lid_h = neck_r * rng.uniform(1.05, 1.2), rng.uniform(0.02, 0.035) + 0.004
    edge = 0.15 * r
    body = _revolve([(0, 0), (r - edge, 0), (r, edge), (r, h - shoulder), (neck_r, h), (0, h)])
    lid = _cylinder(lid_r, lid_h, (0, 0, h - 0.004 + 0.5 * lid_h))  # overlaps the neck
    return {"body": [body], "lid": [lid]}


def _pistol(rng):
    length, height = rng.uniform(0.15, 0.20), rng.uniform(0.028, 0.036)
    width, grip_l = rng.uniform(0.024, 0.03), rng.uniform(0.09, 0.12)
    grip_d, tilt = rng.uniform(0.035, 0.045), np.radians(rng.uniform(12, 20))
    top = np.array([-0.5 * length + 0.5 * grip_d + 0.01, 0.0, -0.5 * height + 0.005])
    down = np.array([-np.sin(tilt), 0.0, -np.cos(tilt)])
    grip = _box((grip_d, 0.9 * width, grip_l), top + 0.5 * grip_l * down, _rot_y(tilt))
    x = top[0] + 0.5 * grip_d + rng.uniform(0.015, 0.025)
    trigger = _capsule_xz((x, 0, -0.5 * height), (x - 0.006, 0, -0.5 * height - 0.022), 0.004)
    barrel = _box((length, width, height), (0, 0, 0))
    return {"grip": [grip], "barrel": [barrel], "trigger": [trigger]}


def _flashlight(rng):
    body_r, body_l = rng.uniform(0.012, 0.02), rng.uniform(0.12, 0.20)
    head_r, head_l = body_r * rng.uniform(1.3, 1.8), rng.uniform(0.03, 0.05)
    z0, z1 = body_l - 0.005, body_l + head_l
    head = _revolve([(0, z0), (body_r, z0), (head_r, z0 + 0.4 * head_l), (head_r, z1), (0, z1)])
    return {"head": [head], "body": [_cylinder(body_r, body_l, (0, 0, 0.5 * body_l))]}


def _hammer(rng):
    handle_r, handle_l = rng.uniform(0.012, 0.016), rng.uniform(0.20, 0.25)
    head_l, head_w = rng.uniform(0.10, 0.14), rng.uniform(0.022, 0.03)
    head_h, face_l = rng.uniform(0.025, 0.035), rng.uniform(0.015, 0.025)
    z = handle_l - 0.5 * head_h + 0.005
    face_x = 0.5 * head_l + 0.5 * face_l - 0.002  # striking face on the +x end only
    head = [_box((head_l, head_w, head_h), (0, 0, z)),
            _cylinder(0.55 * head_h, face_l + 0.004, (face_x, 0, z), axis=0)]
    return {"head": head, "handle": [_cylinder(handle_r, handle_l, (0, 0, 0.5 * handle_l))]}


def _headphones(rng):
    band_r, tube = rng.uniform(0.075, 0.095), rng.uniform(0.008, 0.012)
    angle0 = np.radians(rng.uniform(-15, -5))
    cup_r, cup_t = rng.uniform(0.035, 0.045), rng.uniform(0.025, 0.035)
    end = band_r * np.array([np.cos(angle0), 0.0, np.sin(angle0)])  # the band's +x end
    right = _cylinder(cup_r, cup_t, (end[0] - 0.5 * cup_t, 0, end[2] - 0.6 * cup_r), axis=0)
    band = _mirrored(_arc_capsules(band_r, 0.0, angle0, 8, tube), 0)
    return {"headband": band, "left_cup": [_mirrored([right], 0)[1]], "right_cup": [right]}


def _lightbulb(rng):
    import trimesh

    base_r, base_l = rng.uniform(0.012, 0.015), rng.uniform(0.022, 0.03)
    bulb_r, stretch = rng.uniform(0.032, 0.042), rng.uniform(1.0, 1.25)
    neck = rng.uniform(0.02, 0.035)
    glass = trimesh.creation.icosphere(subdivisions=3).vertices * [bulb_r, bulb_r, bulb_r * stretch]
    glass[:, 2] += base_l + neck + bulb_r * stretch
    bulb = _hull(np.concatenate([glass, _ring(base_r, base_l - 0.003)]))  # convex teardrop
    base = _revolve([(0, 0), (0.5 * base_r, 0), (base_r, 0.006), (base_r, base_l), (0, base_l)])
    return {"bulb": [bulb], "base": [base]}


def _lock(rng):
    body_w, body_d = rng.uniform(0.05, 0.065), rng.uniform(0.02, 0.03)
    body_h, tube = rng.uniform(0.055, 0.07), rng.uniform(0.005, 0.0075)
    leg_h = rng.uniform(0.03, 0.045)
    span = rng.uniform(0.55, 0.75) * (0.5 * body_w - tube)  # legs stay inside the body
    leg = _capsule_xz((span, 0, body_h - 0.01), (span, 0, body_h + leg_h), tube)
    shackle = _mirrored([leg] + _arc_capsules(span, body_h + leg_h, 0.0, 6, tube), 0)
    return {"shackle": shackle, "body": [_box((body_w, body_d, body_h), (0, 0, 0.5 * body_h))]}


def _knife(rng):
    handle_w, handle_t = rng.uniform(0.018, 0.024), rng.uniform(0.014, 0.018)
    handle_l, blade_l = rng.uniform(0.10, 0.12), rng.uniform(0.11, 0.17)
    blade_w, blade_t = rng.uniform(0.03, 0.045), rng.uniform(0.002, 0.004)
    spine, z0 = 0.5 * handle_w, handle_l - 0.005  # spine in line with the handle's back (x > 0)
    t = np.linspace(0.0, np.pi / 2, 9)  # the edge curves up to the tip on the spine
    outline = [(spine - blade_w, z0), (spine, z0)] + [
        (spine - blade_w * np.cos(a), z0 + blade_l * (0.55 + 0.45 * np.sin(a))) for a in t]
    points = [(x, y, z) for x, z in outline for y in (-0.5 * blade_t, 0.5 * blade_t)]
    handle = _box((handle_w, handle_t, handle_l), (0, 0, 0.5 * handle_l))
    return {"blade": [_hull(points)], "handle": [handle]}


def _usbstick(rng):
    body_w, body_t = rng.uniform(0.018, 0.024), rng.uniform(0.008, 0.011)
    body_l, con_l = rng.uniform(0.085, 0.10), rng.uniform(0.02, 0.025) + 0.003
    connector = _box((0.012, 0.0045, con_l), (0, 0, body_l - 0.003 + 0.5 * con_l))
    body = _box((body_w, body_t, body_l), (0, 0, 0.5 * body_l))
    return {"connector": [connector], "body": [body]}


_BUILDERS = {"bottle": _bottle, "pistol": _pistol, "flashlight": _flashlight, "hammer": _hammer,
             "headphones": _headphones, "lightbulb": _lightbulb, "lock": _lock, "knife": _knife,
             "USBstick": _usbstick}


def _assemble(code: str, category: str, parts: dict) -> ObjectMesh:
    """Concatenate the parts' closed primitives (no booleans) and label every face."""
    vertices, faces, face_part, offset = [], [], [], 0
    for index, name in enumerate(PARTS[category]):
        for mesh in parts[name]:
            vertices.append(mesh.vertices)
            faces.append(mesh.faces + offset)
            face_part.append(np.full(len(mesh.faces), index))
            offset += len(mesh.vertices)
    vertices, faces = np.concatenate(vertices), np.concatenate(faces)
    if not check_mesh(vertices, faces, code):
        raise RuntimeError(f"{code}: demo primitives are not closed (a bug in dhagrasp_warp.demo)")
    obj = ObjectMesh(code=code, vertices=vertices, faces=faces,
                     face_part=np.concatenate(face_part), part_names=PARTS[category],
                     category=category, source=None, watertight=True)
    return normalized(obj)


def demo_object(name: str, variant: int = 0, seed: int = 0) -> ObjectMesh:
    """One demo object: ``name`` is a category (then ``variant`` picks the shape) or a code
    ``demo-<category>-<variant:03d>``. Normalised vertices, physical size in ``scale``."""
    if name.startswith("demo-"):
        category, _, number = name[len("demo-"):].rpartition("-")
        if not number.isdigit():
            raise ValueError(f"{name!r}: a demo code is demo-<category>-<variant>, "
                             f"e.g. demo-bottle-000")
        variant = int(number)
    else:
        category = name
    if category not in _BUILDERS:
        raise ValueError(f"{name!r}: unknown demo category {category!r}; "
                         f"known: {', '.join(CATEGORIES)}")
    if variant < 0:
        raise ValueError(f"{name!r}: variant must be >= 0, got {variant}")
    rng = np.random.default_rng([seed, CATEGORIES.index(category), variant])
    return _assemble(f"demo-{category}-{variant:03d}", category, _BUILDERS[category](rng))


def demo_objects(n_variants: int = 3, seed: int = 0) -> list[ObjectMesh]:
    """``n_variants`` objects of each of the nine categories, category-major order."""
    return [demo_object(category, v, seed) for category in CATEGORIES for v in range(n_variants)]


def write_demo_set(folder, n_variants: int = 3, seed: int = 0) -> list[str]:
    """Write the demo set as ``<folder>/<code>.obj`` plus ``<code>.parts.json`` sidecars (face
    labels, category, scale), readable with ``load_object``. Returns the mesh paths."""
    os.makedirs(folder, exist_ok=True)
    return [write_object(obj, os.path.join(folder, f"{obj.code}.obj"))
            for obj in demo_objects(n_variants, seed)]


# --- listing helpers (a DualHands-Sem-like set of any size) -----------------------------------

def demo_codes(n_variants: int, categories=CATEGORIES) -> list[str]:
    """The codes ``demo-<category>-<000..n_variants-1>`` of ``categories``, category-major order
    (``demo_object(code)`` builds each; variants are independent draws, so the first three of any
    list are the shipped demo set's)."""
    if n_variants < 1:
        raise ValueError(f"n_variants must be >= 1, got {n_variants}")
    unknown = [c for c in categories if c not in _BUILDERS]
    if unknown:
        raise ValueError(f"unknown demo categories {unknown}; known: {', '.join(CATEGORIES)}")
    return [f"demo-{c}-{v:03d}" for c in categories for v in range(n_variants)]


def is_demo_code(name: str) -> bool:
    """True for ``demo-<category>-<digits>`` with a known category."""
    category, _, number = name[len("demo-"):].rpartition("-") if name.startswith("demo-") else ("", "", "")
    return category in _BUILDERS and number.isdigit()
