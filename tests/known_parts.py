"""Known-answer point sets for datums and geometrical tolerances (in the spirit of ISO 10360-6):
a block whose features carry known orientation, location and run-out errors, sampled (with
optional noise along the normals) and placed at a pose; each characteristic's true value computed
from the true geometry, not by the code under test.

The block, in its own frame (mm): top face A (z = 0, the material below), side faces B (x = 0) and
C (y = 0), the material at positive x, y; a Ø20 bore D (axis at (30, 25), tilted by `tilt_deg`
about x, its top centre moved by `shift_mm`) under a Ø30 counterbore whose axis is the bore's
moved by `eccentricity_mm` along x; a bottom face (z = -30) tilted by `bottom_tilt_deg` about y;
and a face E at `angle_deg` + `angle_error_deg` to A.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from metrology.config import FeatureSection

BORE_AT = np.array([30.0, 25.0, 0.0])
BORE_R, COUNTERBORE_R = 10.0, 15.0
BORE_H = (-19.0, -10.5)  # along the bore's axis from its top centre
COUNTERBORE_H = (-6.5, -2.5)  # (gaps of 4 and 2.5 mm: a region's box about one holds none of
# the other, or of the top face, at a 3° tilt)
E_CENTRE = np.array([68.0, 48.0, -12.0])


@dataclass
class KnownBlock:
    """The sampled block: points (n, 3) and normals toward the material, in the cell; each
    patch's point indices; the truth of each characteristic; the regions that select each patch
    (boxes about the posed patch and, for planes, its normal)."""

    points: np.ndarray
    normals: np.ndarray
    patches: dict[str, np.ndarray]
    truth: dict[str, float]
    rotation: np.ndarray
    translation: np.ndarray
    regions: dict[str, dict] = field(default_factory=dict)


def _plane(rng, n, origin, u, v, su, sv):
    a, b = rng.uniform(-su, su, n), rng.uniform(-sv, sv, n)
    return origin + np.outer(a, u) + np.outer(b, v), a


def block(
    rng: np.random.Generator,
    pose_mm_deg=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    *,
    n: int = 300,
    sigma_mm: float = 0.0,
    tilt_deg: float = 0.05,
    shift_mm=(0.01, -0.02),
    eccentricity_mm: float = 0.015,
    bottom_tilt_deg: float = 0.02,
    angle_deg: float = 60.0,
    angle_error_deg: float = 0.05,
) -> KnownBlock:
    """The block at a pose ([x, y, z, rx, ry, rz], mm and deg, as [part] pose_mm_deg), sampled
    with n points a patch and N(0, sigma²) noise along the normals."""
    pts, nrm, names = [], [], []

    def add(name, p, normal):
        pts.append(p)
        nrm.append(np.broadcast_to(normal, p.shape).copy())
        names.append(name)

    ex, ey, ez = np.eye(3)
    top = np.c_[rng.uniform(0, 80, 4 * n), rng.uniform(0, 60, 4 * n), np.zeros(4 * n)]
    top = top[np.hypot(top[:, 0] - BORE_AT[0], top[:, 1] - BORE_AT[1]) > 25.0][:n]
    add("A", top, -ez)
    add("B", np.c_[np.zeros(n), rng.uniform(5, 55, n), rng.uniform(-25, -5, n)], ex)
    add("C", np.c_[rng.uniform(5, 75, n), np.zeros(n), rng.uniform(-25, -5, n)], ey)
    tilt = Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix()
    axis = tilt @ ez
    top_centre = BORE_AT + np.r_[shift_mm, 0.0]
    for name, radius, (h0, h1), offset in (
        ("D", BORE_R, BORE_H, np.zeros(3)),
        ("CB", COUNTERBORE_R, COUNTERBORE_H, np.array([eccentricity_mm, 0.0, 0.0])),
    ):
        t, h = rng.uniform(0, 2 * np.pi, n), rng.uniform(h0, h1, n)
        radial = np.c_[np.cos(t), np.sin(t), np.zeros(n)] @ tilt.T
        add(name, top_centre + offset + np.outer(h, axis) + radius * radial, radial)
    bottom_n = Rotation.from_euler("y", bottom_tilt_deg, degrees=True).as_matrix() @ ez
    bu = np.cross(ey, bottom_n)
    bottom, _ = _plane(rng, n, np.array([40.0, 30.0, -30.0]), bu / np.linalg.norm(bu), ey, 35, 25)
    add("F", bottom, bottom_n)  # material above the bottom face
    # E: the material on the side its normal points to; its plane at angle_deg (+ error) to A
    turn = Rotation.from_euler("y", -(angle_deg + angle_error_deg), degrees=True).as_matrix()
    e_normal = turn @ -ez  # toward the material: A's, turned
    eu = np.cross(ey, e_normal)
    e_pts, _ = _plane(rng, n, E_CENTRE, eu / np.linalg.norm(eu), ey, 6, 6)
    add("E", e_pts, e_normal)

    points, normals = np.concatenate(pts), np.concatenate(nrm)
    patches, start = {}, 0
    for name, p in zip(names, pts, strict=True):
        patches[name] = np.arange(start, start + len(p))
        start += len(p)

    # the truth, from the true geometry
    truth = {}
    length = np.ptp((points[patches["D"]] - top_centre) @ axis)
    truth["perpendicularity_D_A"] = float(length * np.linalg.norm(np.cross(axis, ez)))
    h_d = (points[patches["D"]] - top_centre) @ axis
    ends = top_centre + np.outer([h_d.min(), h_d.max()], axis)
    truth["position_D_ABC"] = float(2 * np.linalg.norm((ends - BORE_AT)[:, :2], axis=1).max())
    truth["parallelism_F_A"] = float(np.ptp(points[patches["F"]] @ ez))
    zone = Rotation.from_euler("y", -angle_deg, degrees=True).as_matrix() @ ez
    truth["angularity_E_A"] = float(np.ptp(points[patches["E"]] @ zone))

    def from_axis(q):
        d = q - top_centre
        return np.linalg.norm(d - np.outer(d @ axis, axis), axis=1)

    truth["coaxiality_CB_D"] = 2 * eccentricity_mm
    truth["runout_CB_D"] = float(np.ptp(from_axis(points[patches["CB"]])))
    truth["perpendicularity_B_A"] = float(np.ptp(points[patches["B"]] @ ex))

    if sigma_mm > 0:
        points = points + rng.normal(0.0, sigma_mm, len(points))[:, None] * normals
    rotation = Rotation.from_euler("xyz", pose_mm_deg[3:], degrees=True).as_matrix()
    translation = np.asarray(pose_mm_deg[:3], dtype=float)
    points, normals = points @ rotation.T + translation, normals @ rotation.T
    known = KnownBlock(points, normals, patches, truth, rotation, translation)
    for name, idx in patches.items():
        q = points[idx]
        region: dict = {
            "box_min_mm": tuple(q.min(axis=0) - 0.5),
            "box_max_mm": tuple(q.max(axis=0) + 0.5),
        }
        if name in ("A", "B", "C", "E", "F"):
            region |= {"normal": tuple(normals[idx[0]]), "max_angle_deg": 5.0}
        known.regions[name] = region
    return known


def sections(known: KnownBlock) -> dict[str, FeatureSection]:
    """The datum features and the characteristics of the block, by name."""
    r = known.regions
    out = {
        "A": FeatureSection(name="A", type="flatness", tol_plus_mm=0.05, datum="A", region=r["A"]),
        "B": FeatureSection(name="B", type="flatness", tol_plus_mm=0.05, datum="B", region=r["B"]),
        "C": FeatureSection(name="C", type="flatness", tol_plus_mm=0.05, datum="C", region=r["C"]),
        "D": FeatureSection(
            name="D",
            type="cylindricity",
            tol_plus_mm=0.05,
            datum="D",
            filter_upr=0,
            filter_cutoff_mm=0.0,
            region=r["D"],
        ),
    }
    gdt = {
        "perpendicularity_D_A": dict(
            type="perpendicularity", geometry="cylinder", tol_diameter_mm=0.05, datums=["A"], at="D"
        ),
        "position_D_ABC": dict(
            type="position",
            geometry="cylinder",
            nominal_position_mm=tuple(BORE_AT),
            tol_diameter_mm=0.1,
            datums=["A", "B", "C"],
            at="D",
        ),
        "parallelism_F_A": dict(type="parallelism", tol_plus_mm=0.05, datums=["A"], at="F"),
        "angularity_E_A": dict(
            type="angularity", nominal_deg=60.0, tol_plus_mm=0.05, datums=["A"], at="E"
        ),
        "coaxiality_CB_D": dict(type="coaxiality", tol_diameter_mm=0.05, datums=["D"], at="CB"),
        "runout_CB_D": dict(type="total_runout", tol_plus_mm=0.05, datums=["D"], at="CB"),
        "perpendicularity_B_A": dict(
            type="perpendicularity", tol_plus_mm=0.05, datums=["A"], at="B"
        ),
    }
    for name, keys in gdt.items():
        at = keys.pop("at")
        out[name] = FeatureSection(name=name, region=r[at], **keys)
    return out
