"""The part's nominal: its reference mesh (a benchmark generator's, or a file's) and the nominal
circumscribed diameter of its section."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from metrology.config import Job, PartSection
from metrology.errors import JobError, MetrologyError
from metrology.geometry import ClosestPoints
from metrology.measure.features import select
from metrology.measure.metrics import REACH_TOLERANCE_MM, reference_samples, section_diameter_mm
from metrology.parts import PARTS

SECTION_BAND_MM = 1e-6  # a mesh's own section lies in its plane: no band to carry across
METRES_SUSPECT_MM = 2.0  # a part mesh smaller than this across was drawn in metres, not mm
REACH_SAMPLES = 5000  # samples of the touchable surface a feature region is checked against


def part_pose(pose_mm_deg) -> np.ndarray:
    """The 4 × 4 transform of [x, y, z, rx, ry, rz] (mm, deg; turned about the fixed x, y, z in
    that order, then moved)."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler("xyz", pose_mm_deg[3:], degrees=True).as_matrix()
    out[:3, 3] = pose_mm_deg[:3]
    return out


def reference_mesh(part: PartSection) -> trimesh.Trimesh:
    """The part's reference mesh (mm) where it stands in the cell (`pose_mm_deg`): the
    generator's, or the file's, which must be a closed, outward-wound surface of finite vertices
    in millimetres (MetrologyError naming the file)."""
    mesh = _unposed_mesh(part)
    if part.pose_mm_deg is not None:
        mesh = mesh.copy()
        mesh.apply_transform(part_pose(part.pose_mm_deg))
    return mesh


def nominal_mesh(part: PartSection) -> trimesh.Trimesh:
    """The part's nominal model in its own frame (mm): `[part] nominal` (a file, checked as a
    part mesh is), or the part's own mesh or generator, unposed."""
    if part.nominal is not None:
        return checked_mesh_file(part.nominal)
    return _unposed_mesh(part)


def _unposed_mesh(part: PartSection) -> trimesh.Trimesh:
    if part.generator is not None:
        return PARTS[part.generator].mesh(part.params)
    assert part.mesh is not None
    return checked_mesh_file(part.mesh)


def checked_mesh_file(path: str) -> trimesh.Trimesh:
    """A part mesh file: readable, triangles, finite, in mm, watertight, wound outward
    (MetrologyError naming the file)."""
    try:
        mesh = trimesh.load(path, force="mesh", process=False)  # NaN vertices kept to see
    except Exception as exc:  # noqa: BLE001 - trimesh raises anything on a damaged file
        raise MetrologyError(
            f"{path}: not a readable STL, PLY or OBJ mesh ({type(exc).__name__}: {exc})"
        ) from None
    vertices = np.asarray(getattr(mesh, "vertices", np.empty((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.empty((0, 3))))
    if not isinstance(mesh, trimesh.Trimesh) or len(faces) == 0:
        raise MetrologyError(f"{path}: holds no triangles (an empty or unreadable mesh)")
    bad = int((~np.isfinite(vertices).all(axis=1)).sum())
    if bad:
        raise MetrologyError(
            f"{path}: {bad} of its {len(vertices)} vertices are not finite numbers (NaN or "
            "infinite)"
        )
    mesh.process()  # what trimesh.load does by default: merge duplicate vertices
    size = float(np.ptp(vertices, axis=0).max())
    if size < METRES_SUSPECT_MM:
        raise MetrologyError(
            f"{path}: the part is {size:g} mm across: is the mesh in metres? (part meshes "
            "are in millimetres)"
        )
    if not mesh.is_watertight:
        raise MetrologyError(
            f"{path}: the part mesh is not watertight (the simulator needs a closed surface)"
        )
    if mesh.volume < 0:
        raise MetrologyError(
            f"{path}: its faces are wound inward (the enclosed volume is "
            f"{mesh.volume:.0f} mm³): the material would be outside; flip the normals"
        )
    return mesh


def checked_reference(job: Job) -> trimesh.Trimesh:
    """The job's reference mesh, checked against the job: the workspace box meets the part and
    the probe starts in free space. JobError naming the job file and the key otherwise (what
    `metrology validate` reports and a run refuses before it opens the cell)."""
    where = f"{job.source}: " if job.source is not None else ""
    try:
        mesh = reference_mesh(job.part)
    except MetrologyError as exc:
        key = "part.mesh" if job.part.mesh is not None else "part.params"
        raise JobError(f"{where}{key}: {exc}") from None
    if job.part.nominal is not None:
        try:
            nominal_mesh(job.part)
        except MetrologyError as exc:
            raise JobError(f"{where}part.nominal: {exc}") from None
    part = job.part
    lo, hi = np.asarray(part.workspace_min_mm), np.asarray(part.workspace_max_mm)
    low, high = mesh.bounds
    if np.any(hi < low) or np.any(lo > high):
        raise JobError(
            f"{where}part.workspace_max_mm: the workspace box {lo.tolist()} – {hi.tolist()} mm "
            f"does not meet the part (its bounds {np.round(low, 2).tolist()} – "
            f"{np.round(high, 2).tolist()} mm)"
        )
    radius = job.probe_spec.tip_radius_mm
    start = np.asarray(part.start_mm, dtype=np.float64)
    distance = float(ClosestPoints(mesh).signed_distances(start[None])[0])
    if distance < radius:
        inside = "inside the material" if distance < 0 else "in contact with the part"
        raise JobError(
            f"{where}part.start_mm: the probe tip (radius {radius:g} mm) at {start.tolist()} mm "
            f"would start {inside} (its centre is {distance:.2f} mm from the surface): start in "
            "free space"
        )
    _check_touches(job, mesh, where)
    return mesh


def _check_touches(job: Job, mesh: trimesh.Trimesh, where: str) -> None:
    """Each touch's standoff in free space, and its nominal point within its search of the
    part's surface along the approach (what the program asks must be touchable): JobError naming
    the step and the touch otherwise."""
    radius = job.probe_spec.tip_radius_mm
    surface = ClosestPoints(mesh)
    low, high = mesh.bounds
    for i, step in enumerate(job.steps):
        if step.type == "explore":  # its own box meets the part, its start is free
            lo, hi = (np.asarray(c, dtype=np.float64) for c in job.explore_box(step))
            if np.any(hi < low) or np.any(lo > high):
                raise JobError(
                    f"{where}steps[{i}]: the box {lo.tolist()} – {hi.tolist()} mm of explore "
                    f"step {step.name!r} does not meet the part"
                )
            start = np.asarray(job.explore_start(step), dtype=np.float64)
            gap = float(surface.signed_distances(start[None])[0])
            if gap < radius:
                how = "inside" if gap < 0 else "in contact with"
                raise JobError(
                    f"{where}steps[{i}].start_mm: the probe tip (radius {radius:g} mm) at "
                    f"{start.tolist()} mm would start {how} the part (its centre {gap:.2f} mm "
                    "from the surface)"
                )
            continue
        touches = step.touches()
        points = np.array([p for p, _ in touches])
        dirs = np.array([u for _, u in touches])
        standoff = points - (radius + step.standoff_mm) * dirs
        clear = surface.signed_distances(standoff)
        for k in np.flatnonzero(clear < radius):
            inside = "inside the material" if clear[k] < 0 else "in contact with the part"
            raise JobError(
                f"{where}steps[{i}]: touch {k + 1} of {len(touches)} ({step.name!r}) would start "
                f"{inside}: the tip (radius {radius:g} mm) at its standoff "
                f"{np.round(standoff[k], 3).tolist()} mm has its centre {clear[k]:.2f} mm from "
                "the surface (check the point and its direction)"
            )
        off = np.abs(surface.signed_distances(points))
        for k in np.flatnonzero(off > step.standoff_mm + step.search_mm):
            raise JobError(
                f"{where}steps[{i}]: touch {k + 1} of {len(touches)} ({step.name!r}) at "
                f"{np.round(points[k], 3).tolist()} mm lies {off[k]:.2f} mm from the part's "
                f"surface, beyond its standoff and search ({step.standoff_mm:g} + "
                f"{step.search_mm:g} mm): it would find nothing"
            )


def nominal_section(
    part: PartSection, mesh: trimesh.Trimesh, tip_radius_mm: float | None = None
) -> tuple[float | None, float | None]:
    """The section height of the diameter metric and the reference's circumscribed diameter there
    (mm); a part from a file without `section_z_mm` has neither. A file's (or a posed part's)
    section is that of the surface the probe (`tip_radius_mm`) can touch from the workspace box."""
    z = part.section_z_mm
    if part.generator is not None:
        spec = PARTS[part.generator]
        p = spec.params(part.params)
        z = z if z is not None else spec.section_z(p)
        if part.pose_mm_deg is None:
            return z, spec.nominal_diameter_mm(p, z)
    if z is None:
        return None, None
    section = mesh.section(plane_origin=[0, 0, z], plane_normal=[0, 0, 1])  # a posed part's
    if section is None:
        return z, None
    points = _touchable(mesh, np.asarray(section.vertices, dtype=np.float64), part, tip_radius_mm)
    return z, section_diameter_mm(points, z, SECTION_BAND_MM)


def _touchable(
    mesh: trimesh.Trimesh, points: np.ndarray, part: PartSection, tip_radius_mm: float | None
) -> np.ndarray:
    """The surface points the probe can touch from inside the workspace box: the tip's centre,
    one radius out along the surface normal, in the box and off the part (as the metrics'
    reference points are). A block's outer outline is not the pocket's section."""
    if tip_radius_mm is None or not len(points):
        return points
    surface = ClosestPoints(mesh)
    centres = points + tip_radius_mm * surface.face_normals_at(points)
    lo, hi = np.asarray(part.workspace_min_mm), np.asarray(part.workspace_max_mm)
    inside = np.all((centres >= lo - 1e-6) & (centres <= hi + 1e-6), axis=1)
    clear = np.zeros(len(points), dtype=bool)
    if inside.any():
        distances = surface.distances(centres[inside])
        clear[inside] = distances >= tip_radius_mm - REACH_TOLERANCE_MM
    return points[clear]


def job_warnings(job: Job, mesh: trimesh.Trimesh) -> list[str]:
    """What a valid job will not get, one `key: message` line each: `Job.warnings()`, and a
    feature region holding none of the surface the tip can touch from the workspace box (the
    tip's centre one radius out along the normal, in the box and off the part; shadowed surface,
    a floor below the box's reach, fails it) nor any touch step's point, which can only end
    `not_measured`."""
    out = job.warnings()
    if not job.features:
        return out
    found = []
    for lo, hi in job.explore_boxes():
        try:
            found.append(
                reference_samples(
                    mesh,
                    lo,
                    hi,
                    job.probe_spec.tip_radius_mm,
                    n=REACH_SAMPLES,
                    rng=np.random.default_rng(job.seed),
                )
            )
        except ValueError:  # hardly any touchable surface from this box
            continue
    if not found:  # the regions cannot be judged from it
        return out + ["part: the tip can touch almost none of the part from the workspace box"]
    points = np.concatenate(found)
    inward = -ClosestPoints(mesh).face_normals_at(points)  # features' normals face the material
    touched = [t for step in job.program if step.type == "touch" for t in step.touches()]
    if touched:  # a touch lands near its nominal point, its normal along the approach
        points = np.r_[points, np.array([p for p, _ in touched])]
        inward = np.r_[inward, np.array([u for _, u in touched])]
    for i, feature in enumerate(job.features):
        for name, region in (("region", feature.region), ("region_to", feature.region_to)):
            if region is None:
                continue
            key = f"features[{i}].{name}"
            if any(line.startswith(f"{key}: ") for line in out):
                continue  # already beyond the workspace's reach
            if not select(points, inward, region).any():
                out.append(
                    f"{key}: holds none of the surface the tip can touch from the workspace box "
                    f"{'or the touch steps ' if touched else ''}(0 of {len(points)} samples of "
                    f"it): {feature.name!r} will be not_measured"
                )
    return out
