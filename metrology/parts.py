"""The eight parametric benchmark parts of the paper (OBJ.1-OBJ.8), as watertight meshes in mm.

Cavities open upward with their top face at z = 0, cut into a round block; exterior parts stand
on a round plate whose top is z = 0. Every part is a stack of star-shaped horizontal sections, so
one ring builder makes all of them and the exact section outline gives the nominal diameters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from metrology.geometry import min_enclosing_circle

N_THETA = 360
BLOCK_RADIUS_MM = 75.0
PLATE_RADIUS_MM = 90.0
PLATE_THICKNESS_MM = 10.0

Params = dict[str, float]
SIZE_RANGE_MM = (1.0, 500.0)  # every length parameter of a generator
ANGLE_RANGE_DEG = (0.0, 75.0)  # every angle parameter


@dataclass(frozen=True)
class PartSpec:
    """One benchmark part: its parameters and the functions that describe its sections."""

    name: str
    title: str
    type: str  # "cavity" | "exterior"
    defaults: Params
    outline: Callable[[Params, float, np.ndarray], np.ndarray]  # (p, z, theta) -> (n, 2) xy
    z_levels: Callable[[Params], np.ndarray]  # ring heights along the feature surface
    section_z: Callable[[Params], float]  # default section height for the diameter metric
    description: str = ""
    extent: Callable[[Params], float] = field(default=lambda p: 40.0)  # largest radius (mm)
    conditions: Callable[[Params], list[str]] = field(default=lambda p: [])  # "key: problem"
    apex: Callable[[Params], float] | None = None  # exterior parts closed by a point: its height
    # a cavity's block as a rectangle (its half sides along x and y, mm) instead of the round one
    block_half_mm: Callable[[Params], tuple[float, float]] | None = None

    def params(self, overrides: Params | None = None) -> Params:
        """The part's parameters: its defaults with the given overrides."""
        p = dict(self.defaults)
        p.update(overrides or {})
        return p

    def height(self, p: Params) -> float:
        """Depth of a cavity (positive) or height of an exterior part (mm)."""
        z = self.z_levels(p)
        return float(abs(z[-1] - z[0])) if self.type == "cavity" else float(z[-1])

    def nominal_diameter_mm(self, p: Params, z: float | None = None) -> float:
        """Diameter of the minimum circumscribed circle of the true section at height z."""
        z = self.section_z(p) if z is None else z
        theta = np.linspace(0, 2 * np.pi, 7200, endpoint=False)
        _, radius = min_enclosing_circle(self.outline(p, z, theta))
        return 2 * radius

    def problems(self, overrides: Params | None = None) -> list[str]:
        """What is wrong with these parameters, one line each (`params.<name>: …`): lengths and
        angles out of range, a cavity wider than its block, the part's own conditions (an exterior
        part's plate is made wide enough: `plate_radius_mm`)."""
        p = self.params(overrides)
        out = []
        for key, value in sorted(p.items()):
            lo, hi = SIZE_RANGE_MM if key.endswith("_mm") else ANGLE_RANGE_DEG
            unit = "mm" if key.endswith("_mm") else "deg"
            if not lo <= value <= hi:
                out.append(f"params.{key}: must be in [{lo:g}, {hi:g}] {unit} (got {value:g})")
        if out:
            return out
        room = BLOCK_RADIUS_MM if self.type == "cavity" else plate_radius_mm(self, p)
        if self.block_half_mm is not None:
            room = min(self.block_half_mm(p))
        if self.extent(p) > room - 5.0:
            what = "block" if self.type == "cavity" else "plate"
            out.append(
                f"params: the part reaches {self.extent(p):.1f} mm from its axis; the {what} it "
                f"is {'cut into' if self.type == 'cavity' else 'standing on'} has radius "
                f"{room:g} mm (at most {room - 5.0:g})"
            )
        out += [f"params.{line}" for line in self.conditions(p)]
        return out

    def mesh(self, overrides: Params | None = None):
        """The part as a watertight trimesh.Trimesh in mm."""
        return build_mesh(self, self.params(overrides))


def _polar(r: np.ndarray, theta: np.ndarray, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    return np.column_stack([cx + r * np.cos(theta), cy + r * np.sin(theta)])


def _rectangle(half_x: float, half_y: float, n: int) -> np.ndarray:
    """n points round a rectangle centred on the axis, counter-clockwise from +x, its four corners
    among them (so each side is one exact plane), the rest spread by angle between them."""
    corner = np.degrees(np.arctan2(half_y, half_x))
    corners = np.array([corner, 180 - corner, 180 + corner, 360 - corner])
    angles = np.sort(np.r_[corners, np.linspace(0, 360, n - 4, endpoint=False)])
    t = np.radians(angles)
    c, s = np.cos(t), np.sin(t)
    with np.errstate(divide="ignore"):
        r = np.minimum(
            np.where(np.abs(c) > 1e-12, half_x / np.abs(c), np.inf),
            np.where(np.abs(s) > 1e-12, half_y / np.abs(s), np.inf),
        )
    return np.column_stack([r * c, r * s])


def _bore(p, z, theta):
    return _polar(np.full_like(theta, p["diameter_mm"] / 2), theta)


def _inclined(p, z, theta):
    # A cylinder whose axis leaves the top centre tilted by tilt_deg toward +x: its horizontal
    # section is an ellipse (semi-axes r/cos(tilt) along x, r along y) whose centre drifts with
    # depth.
    t = np.radians(p["tilt_deg"])
    r = p["diameter_mm"] / 2
    return np.column_stack([-z * np.tan(t) + r / np.cos(t) * np.cos(theta), r * np.sin(theta)])


def _irregular(p, z, theta):
    r = p["radius_mm"] * (
        1 + 0.15 * np.sin(2 * theta) + 0.10 * np.cos(3 * theta) + 0.05 * np.sin(5 * theta)
    )
    return _polar(r, theta)


def _emoji(p, z, theta):
    r = np.full_like(theta, p["face_diameter_mm"] / 2)
    ear_r, offset = p["ear_diameter_mm"] / 2, p["ear_offset_mm"]
    for ear in np.radians([90 - p["ear_angle_deg"], 90 + p["ear_angle_deg"]]):
        phi = theta - ear
        s, c = np.sin(phi), np.cos(phi)
        disc = ear_r**2 - (offset * s) ** 2
        far = np.where((disc >= 0) & (c > 0), offset * c + np.sqrt(np.clip(disc, 0, None)), 0.0)
        r = np.maximum(r, far)
    return _polar(r, theta)


def _frustum(p, z, theta):
    frac = np.clip(z / p["height_mm"], 0, 1)
    r = p["base_diameter_mm"] / 2 + frac * (p["top_diameter_mm"] - p["base_diameter_mm"]) / 2
    return _polar(np.full_like(theta, r), theta)


def _hemisphere(p, z, theta):
    big_r = p["radius_mm"]
    return _polar(np.full_like(theta, np.sqrt(max(big_r**2 - z**2, 0.0))), theta)


def _dome_rho(p, z):
    h, s, cut = p["height_mm"], p["sigma_mm"], p["rim_radius_mm"]
    z_rim = h * np.exp(-(cut**2) / (2 * s**2))
    if z <= z_rim:
        return cut
    return s * np.sqrt(2 * np.log(h / z))


def _dome(p, z, theta):
    return _polar(np.full_like(theta, _dome_rho(p, z)), theta)


def _hexagon(p, z, theta):
    frac = np.clip(z / p["height_mm"], 0, 1)
    circ = p["base_circumradius_mm"] + frac * (p["top_circumradius_mm"] - p["base_circumradius_mm"])
    sector = np.mod(theta, np.pi / 3) - np.pi / 6
    return _polar(circ * np.cos(np.pi / 6) / np.cos(sector), theta)


def _sphere_on_stem(p, z, theta):
    """A reference sphere (radius R, centre at height h) on a cylindrical stem."""
    big_r, h, stem = p["diameter_mm"] / 2, p["centre_z_mm"], p["stem_diameter_mm"] / 2
    dz = z - h
    r = np.sqrt(max(big_r**2 - dz**2, 0.0)) if z >= h - np.sqrt(big_r**2 - stem**2) else stem
    return _polar(np.full_like(theta, r), theta)


def _sphere_levels(p):
    big_r, h, stem = p["diameter_mm"] / 2, p["centre_z_mm"], p["stem_diameter_mm"] / 2
    junction = -np.arcsin(np.sqrt(big_r**2 - stem**2) / big_r) if stem < big_r else 0.0
    phi = np.linspace(junction, np.pi / 2, 360)[
        :-1
    ]  # from the stem junction to just below the pole
    return np.concatenate([[0.0], h + big_r * np.sin(phi)])


def _straight(depth_key: str, n: int = 2):
    return lambda p: np.linspace(0.0, -p[depth_key], n)


def _hemisphere_levels(p):
    phi = np.linspace(0, np.pi / 2, 181)[:-1]
    return p["radius_mm"] * np.sin(phi)


def _dome_levels(p):
    h, s, cut = p["height_mm"], p["sigma_mm"], p["rim_radius_mm"]
    rho = np.linspace(cut, 0.5, 240)
    return np.concatenate([[0.0], h * np.exp(-(rho**2) / (2 * s**2))])


STEP_MM = 1e-4  # a step's face: two rings this far apart in z, the upper one at the upper radius


def _stepped(p, z, theta):
    upper = z >= -p["step_depth_mm"] - STEP_MM / 2
    return _polar(
        np.full_like(theta, p["upper_diameter_mm" if upper else "lower_diameter_mm"] / 2), theta
    )


def _stepped_levels(p):
    step = p["step_depth_mm"]
    return np.array([0.0, -step, -step - STEP_MM, -p["depth_mm"]])


def _rounded(p, z, theta):
    """A rectangle (length along x, width along y) with round corners; a slot when the corner
    radius is half the width."""
    a, b, rc = p["length_mm"] / 2, p["width_mm"] / 2, p["corner_radius_mm"]
    c, s = np.abs(np.cos(theta)), np.abs(np.sin(theta))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = np.where(c > 0, a / c, np.inf)  # on the x = ±a side
        t_top = np.where(s > 0, b / s, np.inf)  # on the y = ±b side
    cx, cy = a - rc, b - rc  # the corner's centre
    uc = c * cx + s * cy
    t_corner = uc + np.sqrt(np.maximum(uc**2 - cx**2 - cy**2 + rc**2, 0.0))
    r = np.where(t_side * s <= cy, t_side, np.where(t_top * c <= cx, t_top, t_corner))
    return _polar(r, theta)


def _elliptical(p, z, theta):
    a, b = p["major_axis_mm"] / 2, p["minor_axis_mm"] / 2
    return _polar(a * b / np.hypot(b * np.cos(theta), a * np.sin(theta)), theta)


def _countersink(p, z, theta):
    top, bottom = p["top_diameter_mm"] / 2, p["bottom_diameter_mm"] / 2
    frac = np.clip(-z / p["depth_mm"], 0, 1)
    return _polar(np.full_like(theta, top + frac * (bottom - top)), theta)


def _boss_radius(p, z):
    r, h = p["diameter_mm"] / 2, p["height_mm"]
    if "chamfer_mm" in p:
        return r - max(z - (h - p["chamfer_mm"]), 0.0)
    f = p["fillet_mm"]
    below = max(z - (h - f), 0.0)
    return r - f + np.sqrt(max(f**2 - below**2, 0.0))


def _boss(p, z, theta):
    return _polar(np.full_like(theta, _boss_radius(p, z)), theta)


def _boss_levels(p):
    h = p["height_mm"]
    if "chamfer_mm" in p:
        return np.array([0.0, h - p["chamfer_mm"], h])
    f = p["fillet_mm"]
    return np.concatenate([[0.0], h - f + f * np.sin(np.linspace(0, np.pi / 2, 25))])


def _sphere_cap(p, z, theta):
    big_r, h = p["diameter_mm"] / 2, p["centre_z_mm"]
    return _polar(np.full_like(theta, np.sqrt(max(big_r**2 - (z - h) ** 2, 0.0))), theta)


def _sphere_cap_levels(p):
    big_r, h = p["diameter_mm"] / 2, p["centre_z_mm"]
    phi = np.linspace(np.arcsin(-h / big_r), np.pi / 2, 181)[:-1]
    return h + big_r * np.sin(phi)


def _edge_fits(key: str):
    """The conditions on a boss's top-edge chamfer or fillet: below its height and its radius."""

    def problems(p):
        return _smaller(key, "height_mm")(p) + [
            f"{key}: must be below the radius ({p[key]:g} >= {p['diameter_mm'] / 2:g})"
        ] * (p[key] >= p["diameter_mm"] / 2)

    return problems


def _smaller(small: str, big: str):
    """The condition that one length stays below another."""
    return lambda p: (
        [f"{small}: must be below {big} ({p[small]:g} >= {p[big]:g})"] * (p[small] >= p[big])
    )


PARTS: dict[str, PartSpec] = {
    spec.name: spec
    for spec in [
        PartSpec(
            "obj1",
            "OBJ.1 cylindrical hole",
            "cavity",
            {"diameter_mm": 60.0, "depth_mm": 30.0},
            _bore,
            _straight("depth_mm"),
            lambda p: -p["depth_mm"] / 2,
            "Ø60 bore, 30 deep",
            lambda p: p["diameter_mm"] / 2,
        ),
        PartSpec(
            "obj2",
            "OBJ.2 inclined bore",
            "cavity",
            {"diameter_mm": 60.0, "depth_mm": 30.0, "tilt_deg": 15.0},
            _inclined,
            _straight("depth_mm"),
            lambda p: -p["depth_mm"] / 2,
            "Ø60 bore, axis tilted 15° toward +x, 30 deep",
            lambda p: (
                p["diameter_mm"] / 2 / np.cos(np.radians(p["tilt_deg"]))
                + p["depth_mm"] * np.tan(np.radians(p["tilt_deg"]))
            ),
        ),
        PartSpec(
            "obj3",
            "OBJ.3 irregular pocket",
            "cavity",
            {"radius_mm": 30.0, "depth_mm": 25.0},
            _irregular,
            _straight("depth_mm"),
            lambda p: -p["depth_mm"] / 2,
            "r(θ) = 30(1 + 0.15 sin2θ + 0.10 cos3θ + 0.05 sin5θ), 25 deep",
            lambda p: 1.3 * p["radius_mm"],
        ),
        PartSpec(
            "obj4",
            "OBJ.4 emoji pocket",
            "cavity",
            {
                "face_diameter_mm": 80.0,
                "ear_diameter_mm": 40.0,
                "ear_offset_mm": 40.0,
                "ear_angle_deg": 45.0,
                "depth_mm": 20.0,
            },
            _emoji,
            _straight("depth_mm"),
            lambda p: -p["depth_mm"] / 2,
            "Ø80 face with two Ø40 ears 40 out at ±45° from +y, 20 deep",
            lambda p: p["ear_offset_mm"] + p["ear_diameter_mm"] / 2,
        ),
        PartSpec(
            "obj5",
            "OBJ.5 conical frustum",
            "exterior",
            {"base_diameter_mm": 80.0, "top_diameter_mm": 40.0, "height_mm": 30.0},
            _frustum,
            lambda p: np.linspace(0, p["height_mm"], 2),
            lambda p: p["height_mm"] / 2,
            "Ø80 → Ø40 frustum, 30 high",
            lambda p: p["base_diameter_mm"] / 2,
        ),
        PartSpec(
            "obj6",
            "OBJ.6 hemispherical bump",
            "exterior",
            {"radius_mm": 35.0},
            _hemisphere,
            _hemisphere_levels,
            lambda p: p["radius_mm"] / 3.5,
            "R35 hemisphere",
            lambda p: p["radius_mm"],
            apex=lambda p: p["radius_mm"],
        ),
        PartSpec(
            "obj7",
            "OBJ.7 smooth dome",
            "exterior",
            {"height_mm": 25.0, "sigma_mm": 25.0, "rim_radius_mm": 60.0},
            _dome,
            _dome_levels,
            lambda p: p["height_mm"] / 2.5,
            "z = 25·exp(−ρ²/(2·25²)), truncated at ρ = 60",
            lambda p: p["rim_radius_mm"],
            lambda p: (
                [
                    f"rim_radius_mm: must exceed 0.5 mm, where the dome's top is capped (got "
                    f"{p['rim_radius_mm']:g})"
                ]
                * (p["rim_radius_mm"] <= 0.5)
            ),
            apex=lambda p: p["height_mm"],
        ),
        PartSpec(
            "obj8",
            "OBJ.8 hexagonal frustum",
            "exterior",
            {"base_circumradius_mm": 40.0, "top_circumradius_mm": 20.0, "height_mm": 25.0},
            _hexagon,
            lambda p: np.linspace(0, p["height_mm"], 2),
            lambda p: p["height_mm"] / 2,
            "hexagonal frustum, circumradius 40 → 20, 25 high",
            lambda p: p["base_circumradius_mm"],
        ),
        PartSpec(
            "refsphere",
            "Reference sphere Ø25 on a stem",
            "exterior",
            {"diameter_mm": 25.0, "centre_z_mm": 60.0, "stem_diameter_mm": 8.0},
            _sphere_on_stem,
            _sphere_levels,
            lambda p: p["centre_z_mm"],
            "Ø25 probe-qualification sphere, centre 60 above the plate",
            lambda p: p["diameter_mm"] / 2,
            lambda p: (
                [
                    f"stem_diameter_mm: must be below diameter_mm ({p['stem_diameter_mm']:g} >= "
                    f"{p['diameter_mm']:g})"
                ]
                * (p["stem_diameter_mm"] >= p["diameter_mm"])
                + [
                    f"centre_z_mm: the sphere must clear the plate (centre {p['centre_z_mm']:g} <= "
                    f"radius {p['diameter_mm'] / 2:g})"
                ]
                * (p["centre_z_mm"] <= p["diameter_mm"] / 2)
            ),
            apex=lambda p: p["centre_z_mm"] + p["diameter_mm"] / 2,
        ),
        PartSpec(
            "stepped_bore",
            "Stepped bore",
            "cavity",
            {
                "upper_diameter_mm": 70.0,
                "step_depth_mm": 10.0,
                "lower_diameter_mm": 46.0,
                "depth_mm": 30.0,
            },
            _stepped,
            _stepped_levels,
            lambda p: -(p["step_depth_mm"] + p["depth_mm"]) / 2,
            "Ø70 counterbore 10 deep over a Ø46 bore, 30 deep in all",
            lambda p: p["upper_diameter_mm"] / 2,
            lambda p: (
                _smaller("lower_diameter_mm", "upper_diameter_mm")(p)
                + _smaller("step_depth_mm", "depth_mm")(p)
            ),
        ),
        PartSpec(
            "rounded_pocket",
            "Rectangular pocket with round corners",
            "cavity",
            {"length_mm": 70.0, "width_mm": 50.0, "corner_radius_mm": 15.0, "depth_mm": 20.0},
            _rounded,
            _straight("depth_mm"),
            lambda p: -p["depth_mm"] / 2,
            "70 × 50 pocket, corner radius 15, 20 deep (a slot when the radius is half the width)",
            lambda p: float(np.hypot(p["length_mm"], p["width_mm"])) / 2,
            lambda p: (
                _smaller("width_mm", "length_mm")(p)
                + [
                    f"corner_radius_mm: must be at most half the width "
                    f"({p['corner_radius_mm']:g} > "
                    f"{p['width_mm'] / 2:g})"
                ]
                * (p["corner_radius_mm"] > p["width_mm"] / 2)
            ),
        ),
        PartSpec(
            "bored_block",
            "Bored block",
            "cavity",
            {"diameter_mm": 60.0, "depth_mm": 30.0, "length_mm": 140.0, "width_mm": 110.0},
            _bore,
            _straight("depth_mm"),
            lambda p: -p["depth_mm"] / 2,
            "Ø60 bore 30 deep in the middle of a 140 × 110 block (x, y), 45 high: datum faces "
            "for an inspection program",
            lambda p: p["diameter_mm"] / 2,
            block_half_mm=lambda p: (p["length_mm"] / 2, p["width_mm"] / 2),
        ),
        PartSpec(
            "elliptical_pocket",
            "Elliptical pocket",
            "cavity",
            {"major_axis_mm": 70.0, "minor_axis_mm": 50.0, "depth_mm": 20.0},
            _elliptical,
            _straight("depth_mm"),
            lambda p: -p["depth_mm"] / 2,
            "ellipse 70 × 50 (major axis along x), 20 deep",
            lambda p: p["major_axis_mm"] / 2,
            _smaller("minor_axis_mm", "major_axis_mm"),
        ),
        PartSpec(
            "countersink",
            "Conical countersink",
            "cavity",
            {"top_diameter_mm": 90.0, "bottom_diameter_mm": 40.0, "depth_mm": 25.0},
            _countersink,
            _straight("depth_mm"),
            lambda p: -p["depth_mm"] / 2,
            "cone Ø90 at the top to Ø40 at a flat floor 25 down (90° included)",
            lambda p: p["top_diameter_mm"] / 2,
            _smaller("bottom_diameter_mm", "top_diameter_mm"),
        ),
        PartSpec(
            "chamfered_boss",
            "Cylindrical boss, chamfered",
            "exterior",
            {"diameter_mm": 50.0, "height_mm": 25.0, "chamfer_mm": 5.0},
            _boss,
            _boss_levels,
            lambda p: (p["height_mm"] - p["chamfer_mm"]) / 2,
            "Ø50 boss 25 high, 5 × 45° chamfer on its top edge",
            lambda p: p["diameter_mm"] / 2,
            _edge_fits("chamfer_mm"),
        ),
        PartSpec(
            "filleted_boss",
            "Cylindrical boss, filleted",
            "exterior",
            {"diameter_mm": 50.0, "height_mm": 25.0, "fillet_mm": 8.0},
            _boss,
            _boss_levels,
            lambda p: (p["height_mm"] - p["fillet_mm"]) / 2,
            "Ø50 boss 25 high, R8 fillet on its top edge",
            lambda p: p["diameter_mm"] / 2,
            _edge_fits("fillet_mm"),
        ),
        PartSpec(
            "sphere_cap",
            "Sphere on a plate",
            "exterior",
            {"diameter_mm": 60.0, "centre_z_mm": 5.0},
            _sphere_cap,
            _sphere_cap_levels,
            lambda p: p["centre_z_mm"] + p["diameter_mm"] / 4,
            "Ø60 sphere, centre 5 above the plate it sinks into",
            lambda p: p["diameter_mm"] / 2,
            lambda p: (
                [
                    f"centre_z_mm: must be below the radius so the sphere meets the plate "
                    f"({p['centre_z_mm']:g} >= {p['diameter_mm'] / 2:g})"
                ]
                * (p["centre_z_mm"] >= p["diameter_mm"] / 2)
            ),
            apex=lambda p: p["centre_z_mm"] + p["diameter_mm"] / 2,
        ),
    ]
}


def build_mesh(spec: PartSpec, p: Params):
    """Stack rings of N_THETA vertices and join neighbours; both ends close with a fan."""

    theta = np.linspace(0, 2 * np.pi, N_THETA, endpoint=False)
    levels = spec.z_levels(p)

    def ring(xy, z):
        return np.column_stack([xy, np.full(len(xy), z)])

    if spec.type == "cavity":
        depth = spec.height(p)
        bottom = -(depth + 15.0)
        outer = _polar(np.full_like(theta, BLOCK_RADIUS_MM), theta)
        if spec.block_half_mm is not None:
            outer = _rectangle(*spec.block_half_mm(p), N_THETA)
        rings = [ring(outer, bottom), ring(outer, 0.0)]
        rings += [ring(spec.outline(p, z, theta), z) for z in levels]
        first_cap = np.array([0.0, 0.0, bottom])
        floor = spec.outline(p, levels[-1], theta).mean(axis=0)
        last_cap = np.array([floor[0], floor[1], levels[-1]])
    else:
        plate = _polar(np.full_like(theta, plate_radius_mm(spec, p)), theta)
        rings = [ring(plate, -PLATE_THICKNESS_MM), ring(plate, 0.0)]
        rings += [ring(spec.outline(p, z, theta), z) for z in levels]
        first_cap = np.array([0.0, 0.0, -PLATE_THICKNESS_MM])
        top = levels[-1]
        last_cap = np.array([0.0, 0.0, spec.apex(p) if spec.apex is not None else top])
    return _mesh_from_rings(rings, first_cap, last_cap)


def plate_radius_mm(spec: PartSpec, p: Params) -> float:
    """The plate an exterior part stands on: Ø180, or 10 mm wider all round than a part that
    would not fit on that."""
    return max(PLATE_RADIUS_MM, float(np.ceil(spec.extent(p))) + 10.0)


def _mesh_from_rings(rings: list[np.ndarray], first_cap: np.ndarray, last_cap: np.ndarray):
    import trimesh

    n = len(rings[0])
    verts = np.vstack([first_cap[None], *rings, last_cap[None]])
    idx = np.arange(n)
    nxt = (idx + 1) % n
    faces = [np.column_stack([np.zeros(n, int), 1 + nxt, 1 + idx])]
    for k in range(len(rings) - 1):
        a, b = 1 + k * n, 1 + (k + 1) * n
        faces.append(np.column_stack([a + idx, a + nxt, b + nxt]))
        faces.append(np.column_stack([a + idx, b + nxt, b + idx]))
    last = len(verts) - 1
    a = 1 + (len(rings) - 1) * n
    faces.append(np.column_stack([a + idx, a + nxt, np.full(n, last)]))
    mesh = trimesh.Trimesh(verts, np.vstack(faces), process=True)
    mesh.remove_unreferenced_vertices()
    trimesh.repair.fix_normals(mesh)
    if not mesh.is_watertight:
        raise RuntimeError("part mesh is not watertight")
    return mesh
