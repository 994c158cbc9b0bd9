"""From the trained model to the measured surface and its metrics: the runner's path, and
bench/remeasure.py's when it rebuilds a run's surface from its checkpoint."""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from metrology.calibration import calibration_in_use
from metrology.config import GLOBAL_START, PROFILES, FeatureSection, Job, MeasureSection, load_job
from metrology.control import TipSensing
from metrology.errors import NotMeasurable
from metrology.geometry import ClosestPoints
from metrology.gpis import ERGPIS, ContactScatter, FrictionMap, PosteriorErrors, strokes
from metrology.measure import (
    ContactErrors,
    Frame,
    IndependentErrors,
    PointSet,
    ReconstructionMetrics,
    Registration,
    ResidualField,
    compensate,
    feature_result,
    measure_frame,
    nominal_mesh,
    nominal_section,
    reconstruction_metrics,
    reference_samples,
    remove_outliers,
    start_from,
    stroke_rows,
    tip_intrusion,
)
from metrology.results import FeatureResult, fmt_uncertainty, fmt_value

FREE_SPACE_WARN = 0.01  # surface points dropped where the tip had been: a warning above this share
# The contacts' 90 % range about S_recon: noise alone makes 3.29 σ (3.1-3.9 σ on Table I's parts and
# the demo); the generalisation parts the kernel cannot follow, 5-46 σ (BENCHMARKS, issue 24).
SPREAD_OF_NOISE = 3.29
MISFIT_SPREAD_SIGMAS = 4.5
MIN_SPREAD_CONTACTS = 200  # fewer: too few for a 90 % range
FEATURE_STREAM = 1  # a run's random stream of the features' Monte-Carlo draws ([job.seed, 1])
BEST_FIT_STREAM = 2  # ... of a best fit's bootstrap ([job.seed, 2])
ALIGNMENT_STREAM = 3  # ... and of a datum frame's draws ([job.seed, 3])


@dataclass(frozen=True)
class MeasuredSurface:
    """S_recon compensated by the tip radius, the points where the tip had been dropped, outliers
    removed."""

    points: np.ndarray  # (n, 3) surface points (mm)
    normals: np.ndarray  # (n, 3) unit normals toward the material
    centres: np.ndarray  # (n, 3) the probe-centre points they came from
    band: tuple[float, float]  # (μ_min, μ_max) of eq. 6
    extracted: int  # points in the band before the free-space rule and outlier removal
    in_free_space: int = 0  # of those, dropped: inside a contact's tip ball by over the margin
    free_space_depth_mm: float = 0.0  # the deepest of them


@dataclass(frozen=True)
class Reconstruction:
    """What a run reconstructed: the measured surface, the error model the features draw from,
    the metrics of results.json and the triangle mesh of surface_mesh.ply (where one was made)."""

    surface: MeasuredSurface
    errors: PosteriorErrors  # joint posterior draws over surface.points (ERGPIS.surface_errors)
    metrics: dict[str, Any]
    mesh: tuple[np.ndarray, np.ndarray] | None  # vertices (v, 3) mm, faces (f, 3); None: not made
    contacts: PointSet | None = None  # the compensated contacts and their errors
    misfit: ResidualField | None = None  # the contacts' misfit to the surface


FRICTION_MIN_SAMPLES = 50  # sliding contacts a friction map needs
STROKE_MIN_SAMPLES = 10  # located sliding contacts a stroke needs to be summarised
FRICTION_COVERED_SD = 0.05  # the map covers a point where its own sd is below this


@dataclass
class FrictionSurvey:
    """The run's friction: the map at the measured surface's points, its strokes, its metrics."""

    mean: np.ndarray  # (n,) μ at the measured surface's points
    sd: np.ndarray  # (n,) the map's standard deviation there
    strokes: list[dict[str, Any]]  # per stroke: samples, start (mm), mean and sd of μ
    metrics: dict[str, Any]  # results.json metrics.friction


def friction_survey(sensing: TipSensing, points: np.ndarray, job: Job) -> FrictionSurvey | None:
    """The friction map (gpis.FrictionMap) of the run's located sliding contacts at the measured
    surface's points, and their strokes (seed 002's per-stroke mean friction and its variance, the
    roughness proxy); against the simulator's own friction where the cell is simulated. None with
    too few sliding contacts."""
    sliding = sensing.located & np.isfinite(sensing.friction)
    if sliding.sum() < FRICTION_MIN_SAMPLES or not len(points):
        return None
    mu = np.where(sliding, sensing.friction, np.nan)
    survey = FrictionMap(sensing.point_mm[sliding], mu[sliding])
    mean, sd = survey.predict(points)
    groups = [g for g in strokes(sensing.point_mm, mu) if len(g) >= STROKE_MIN_SAMPLES]
    rows = [
        {
            "samples": len(g),
            "start_mm": sensing.point_mm[g[0]].round(3).tolist(),
            "mean": float(np.mean(mu[g])),
            "sd": float(np.std(mu[g], ddof=1)),
        }
        for g in groups
    ]
    covered = sd < FRICTION_COVERED_SD
    metrics: dict[str, Any] = {
        "samples": int(sliding.sum()),
        "median": round(survey.median, 4),
        "map_sd_median": round(float(np.median(sd)), 4),
        "covered": round(float(covered.mean()), 4),
        "strokes": len(rows),
    }
    if rows:
        means = np.array([r["mean"] for r in rows])
        metrics["stroke_mean"] = {
            "min": round(float(means.min()), 4),
            "median": round(float(np.median(means)), 4),
            "max": round(float(means.max()), 4),
        }
        metrics["stroke_sd_median"] = round(float(np.median([r["sd"] for r in rows])), 4)
    if job.cell.backend == "sim":  # the simulator knows its own friction
        truth = job.cell.friction_at(points)
        if covered.any():
            error = mean[covered] - truth[covered]
            metrics["truth_rms_error"] = round(float(np.sqrt(np.mean(error**2))), 4)
        if rows:
            # each stroke on one friction of the simulator's given the nearest of its frictions
            levels = np.unique(
                [job.cell.friction, *(g.friction for g in job.cell.friction_regions)]
            )
            off, wrong, mixed = [], 0, 0
            for r, g in zip(rows, groups, strict=True):
                t = job.cell.friction_at(sensing.point_mm[g])
                off.append(abs(r["mean"] - float(np.median(t))))
                if t.min() != t.max():
                    mixed += 1
                elif levels[np.argmin(np.abs(levels - r["mean"]))] != t[0]:
                    wrong += 1
            metrics["truth_stroke_error_max"] = round(max(off), 4)

            metrics["truth_strokes_misclassified"] = wrong
            metrics["truth_strokes_across_regions"] = mixed
    return FrictionSurvey(mean, sd, rows, metrics)


def texture_survey(
    sensing: TipSensing, job: Job, model: ERGPIS, radius_mm: float
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The texture the ball felt, stroke by stroke (`measure.stroke_rows`: the located contacts'
    path cut at lifts and every 10 mm): the RMS about the stroke's mean of its tip centres'
    distances from the reconstructed surface (µm: the surface GP, ℓ = the kernel's length scale,
    does not follow what is much shorter than ℓ, so this is the surface's content below it, with
    the arm's repeatability in it: the smooth simulated cell reads about 40 µm), and the RMS of the
    normal force about its mean (N). Not an Ra: a ball of the tip's radius bridges what is finer
    than it. With the simulator's lay, the RMS of its own heights at the contacts, the same way.
    The rows, and results.json metrics.texture (empty with no stroke)."""
    p, n = sensing.point_mm, sensing.normal
    groups = stroke_rows(p, sensing.located)
    if not groups or not len(model.contacts):
        return [], {}
    rows = np.concatenate(groups)
    distance = np.full(len(p), np.nan)
    distance[rows] = model.distance_from_surface(p[rows] + radius_mm * n[rows])
    lay = job.cell.texture if job.cell.backend == "sim" and job.cell.texture.amplitude_mm else None
    out = []
    for g in groups:
        row = {
            "samples": len(g),
            "start_mm": p[g[0]].round(3).tolist(),
            "length_mm": float(np.linalg.norm(np.diff(p[g], axis=0), axis=1).sum()),
            "waviness_um": 1000 * float(np.std(distance[g])),
            "force_ripple_n": float(np.nanstd(sensing.normal_force_n[g]))
            if np.isfinite(sensing.normal_force_n[g]).any()
            else float("nan"),
        }
        if lay is not None:
            row["truth_waviness_um"] = 1000 * float(np.std(lay.height_at(p[g])))
        out.append(row)
    column = {k: np.array([r[k] for r in out], dtype=np.float64) for k in out[0] if k != "start_mm"}
    metrics: dict[str, Any] = {
        "strokes": len(out),
        "waviness_um_median": round(float(np.median(column["waviness_um"])), 2),
        "waviness_um_p95": round(float(np.percentile(column["waviness_um"], 95)), 2),
    }
    if np.isfinite(column["force_ripple_n"]).any():
        metrics["force_ripple_n_median"] = round(float(np.nanmedian(column["force_ripple_n"])), 4)
    if lay is not None:
        error = column["waviness_um"] - column["truth_waviness_um"]
        metrics["truth_waviness_um_median"] = round(
            float(np.median(column["truth_waviness_um"])), 2
        )
        metrics["truth_waviness_error_um_median"] = round(float(np.median(error)), 2)
    return out, metrics


def measured_surface(model: ERGPIS, job: Job, radius_mm: float) -> MeasuredSurface:
    """The run's measured surface from its model: S_recon extracted for an offset of the tip
    radius over every explore step's box, compensated; points deeper than `[surface]
    free_space_margin_mm` inside the tip's ball at a contact dropped (`tip_intrusion`);
    statistical outliers removed."""
    found = [model.surface(lo, hi, offset_mm=radius_mm) for lo, hi in job.explore_boxes()]
    centres = np.concatenate([f.points for f in found])
    normals = np.concatenate([f.normals for f in found])
    if len(found) > 1:  # boxes that overlap extract their common part twice: once is enough
        _, first = np.unique(np.round(centres, 6), axis=0, return_index=True)
        first = np.sort(first)
        centres, normals = centres[first], normals[first]
    s = replace(found[0], points=centres, normals=normals)
    points = compensate(s.points, s.normals, radius_mm)
    depth = tip_intrusion(points, model.contacts, radius_mm)
    free = depth > job.surface.free_space_margin_mm
    keep = np.flatnonzero(~free)
    keep = keep[
        remove_outliers(points[keep], job.surface.outlier_neighbors, job.surface.outlier_std_ratio)
    ]
    return MeasuredSurface(
        points[keep],
        s.normals[keep],
        s.points[keep],
        s.band,
        len(points),
        int(free.sum()),
        float(depth[free].max()) if free.any() else 0.0,
    )


def reconstruction_warnings(
    surface: MeasuredSurface,
    misfit: ResidualField | None,
    probing_sigma_mm: float,
    length_scale_mm: float,
) -> list[str]:
    """What a reconstruction must be read with: more than FREE_SPACE_WARN of its surface put where
    the tip had been, or its contacts spread about it wider than MISFIT_SPREAD_SIGMAS of the
    probe's noise (the contact band widened: the kernel does not follow the part)."""
    out = []
    why = (
        f"where the part turns faster than the kernel's {length_scale_mm:g} mm length scale (an "
        "edge, a step, or the rim of what was explored)"
    )
    after = (
        "surface.ply, the mesh, the surface metrics and features fitted to the surface may be off "
        "there{}; features fitted to the contacts keep off the edges"
    )
    n, of = surface.in_free_space, surface.extracted
    if n > FREE_SPACE_WARN * of:
        out.append(
            f"the reconstruction put {n} of its {of} surface points ({n / of:.1%}) up to "
            f"{surface.free_space_depth_mm:.2f} mm inside where the tip had been and felt nothing, "
            f"{why}. Those points are dropped, but {after.format('')}"
        )
    if misfit is not None and len(misfit.residuals) >= MIN_SPREAD_CONTACTS and probing_sigma_mm:
        lo, hi = np.percentile(misfit.residuals, [5, 95])
        if hi - lo > MISFIT_SPREAD_SIGMAS * probing_sigma_mm:
            out.append(
                f"the contacts spread {hi - lo:.2f} mm about the reconstructed surface (90 % of "
                f"them; the probe's noise, σ {probing_sigma_mm:.3f} mm, explains about "
                f"{SPREAD_OF_NOISE * probing_sigma_mm:.2f} mm): the contact band widened {why}; "
                + after.format(" (each feature's model_bias_mm says how far)")
            )
    return out


def contact_evidence(
    model: ERGPIS, radius_mm: float, scatter: ContactScatter, margin_mm: float | None = None
) -> tuple[PointSet, ResidualField, int]:
    """The contacts as the features' evidence: compensated by the tip radius along the surface's
    normals, with their errors as the probe made them (the run's `scatter`), and their misfit to
    the reconstructed surface; and how many were left out of the evidence for lying deeper than
    margin_mm inside another contact's tip ball (compensated along a wrong normal; None: none
    left out). Contacts where the surface has no normal are left out of both."""
    normals, residuals, new_stroke = model.contact_residuals()
    ok = np.linalg.norm(normals, axis=1) > 0.5
    points = compensate(model.contacts[ok], normals[ok], radius_mm) if ok.any() else normals[ok]
    noise = float(np.hypot(scatter.correlated_sd_mm, scatter.white_sd_mm))
    misfit = ResidualField(points, residuals[ok], noise, scatter.inflation)
    free = (
        tip_intrusion(points, model.contacts, radius_mm) > margin_mm
        if margin_mm is not None
        else np.zeros(len(points), dtype=bool)
    )
    stroke = np.cumsum(new_stroke[ok])[~free]  # a stroke whose first contact went still starts
    errors = ContactErrors(
        scatter.correlated_sd_mm,
        scatter.autocorrelation,
        scatter.white_sd_mm,
        np.r_[True, np.diff(stroke) > 0][: len(stroke)],
    )
    centres = model.contacts[ok][~free]
    left_out = PointSet(points[free], normals[ok][free], IndependentErrors(0.0))  # notes only
    evidence = PointSet(points[~free], normals[ok][~free], errors, centres, radius_mm, left_out)
    return evidence, misfit, int(free.sum())


def surface_metrics(
    job: Job,
    mesh: trimesh.Trimesh,
    surface: MeasuredSurface,
    radius_mm: float,
    band_mm: float | None = None,
) -> tuple[ReconstructionMetrics, float | None]:
    """Reconstruction metrics of a measured surface against the reference mesh (the section band
    from the job unless given), and the section height they used (mm)."""
    part = job.part
    z, nominal = nominal_section(part, mesh, radius_mm)
    reference = reference_samples(
        mesh,
        part.workspace_min_mm,
        part.workspace_max_mm,
        radius_mm,
        rng=np.random.default_rng(job.seed),
        start_mm=part.start_mm,
    )
    band = job.surface.section_band_mm if band_mm is None else band_mm
    metrics = reconstruction_metrics(
        surface.points, mesh, reference, z, nominal, band, surface.normals
    )
    return metrics, z


PAPER = "paper"  # measure_features' rules: the surface as it is, no edge rule, no bias term


def measure_alignments(
    job: Job, rec: Reconstruction, rules: MeasureSection | str | None = None
) -> dict[str, Frame | str]:
    """Each of the job's [[alignments]]: its frame from its datum features (fitted as the
    features are, by the rules as `measure_features` takes them), or why it could not be built."""
    use = job.measure if rules is None else None if rules == PAPER else rules
    assert use is None or isinstance(use, MeasureSection)
    out: dict[str, Frame | str] = {}
    registration = None
    for alignment in job.alignments:
        try:
            if alignment.method == "best_fit":
                registration = registration or Registration(nominal_mesh(job.part))
                fitted = (
                    rec.contacts
                    if rec.contacts is not None and len(rec.contacts.points)
                    else rec.surface
                )
                points = fitted.points
                rng = np.random.default_rng([job.seed, BEST_FIT_STREAM])
                locked = tuple(alignment.locked)
                if alignment.start == GLOBAL_START:
                    fit = registration.fit_global(points, fitted.normals, locked, rng)
                    out[alignment.name] = fit.frame
                    continue
                start = None
                if alignment.start is not None:
                    first = out[alignment.start]
                    if not isinstance(first, Frame):
                        raise NotMeasurable(
                            f"its start, alignment {alignment.start}, was not built ({first})"
                        )
                    start = start_from(first, alignment.start_pose_mm_deg)
                fit = registration.fit(points, start=start, locked=locked, rng=rng)
                out[alignment.name] = fit.frame
                continue
            datums = [job.datum_feature(label) for label in alignment.datums]
            out[alignment.name] = measure_frame(
                datums,
                rec.surface.points,
                rec.surface.normals,
                contacts=rec.contacts,
                rules=use,
                errors=rec.errors,
                rng=np.random.default_rng([job.seed, ALIGNMENT_STREAM]),
            )
        except NotMeasurable as exc:
            out[alignment.name] = str(exc)
    return out


def alignment_records(job: Job, frames: dict[str, Frame | str]) -> list[dict[str, Any]]:
    """results.json's alignments: each frame's record, or why it is missing."""
    out = []
    for alignment in job.alignments:
        frame = frames[alignment.name]
        head = {
            "name": alignment.name,
            "method": alignment.method,
            "datums": list(alignment.datums),
        }
        built = frame.record() if isinstance(frame, Frame) else {"not_measured": frame}
        out.append({**head, **built})
    return out


def measure_features(
    job: Job,
    rec: Reconstruction,
    log: logging.Logger | None = None,
    rules: MeasureSection | str | None = None,
    frames: dict[str, Frame | str] | None = None,
) -> list[FeatureResult]:
    """The job's features from a run's reconstruction by the job's [measure] rules (or the rules
    given; PAPER for the paper's way), each in its alignment's frame (`frames`, or measured here);
    each logged when a log is given."""
    use = job.measure if rules is None else None if rules == PAPER else rules
    assert use is None or isinstance(use, MeasureSection)
    if frames is None:
        frames = measure_alignments(job, rec, use)
    rng = np.random.default_rng([job.seed, FEATURE_STREAM])
    results = []
    surface = rec.surface
    profiles = any(f.type in PROFILES for f in job.features)
    nominal = ClosestPoints(nominal_mesh(job.part)) if profiles else None
    for feature in job.features:
        frame = frames.get(feature.alignment) if feature.alignment is not None else None
        r = feature_result(
            feature,
            surface.points,
            surface.normals,
            rec.errors,
            rng,
            contacts=rec.contacts,
            misfit=rec.misfit,
            rules=use,
            datums=job.datums_of(feature),
            frame=frame if isinstance(frame, Frame) else None,
            nominal=nominal,
            sizes=job.size_limits(feature),
        )
        if isinstance(frame, str):
            r = replace(
                r,
                note=f"{r.note}; alignment {feature.alignment} not built ({frame}): its element "
                "is in the cell's frame",
            )
        if log is not None:
            log.info(
                "feature %s: %s %s (U %s, k = 2) %s — %s",
                r.name,
                fmt_value(r.measured),
                r.unit,
                fmt_uncertainty(r.uncertainty, r.uncertainty_lower),
                r.verdict,
                r.note,
            )
        results.append(r)
    return results


def measure_run(
    run_dir: str | Path,
    rules: MeasureSection | str | None = None,
    features: list[FeatureSection] | None = None,
) -> list[FeatureResult]:
    """A run's features measured again from its last checkpoint with today's code, by the runner's
    path (the model rebuilt, the surface extracted, the features' errors from its posterior): for
    benchmarks of a change that touches only the measurement, not the exploration. rules: as
    `measure_features`; features: these instead of the run's own."""
    run_dir = Path(run_dir)
    job = load_job(run_dir / "job.toml")
    if features is not None:
        job = job.model_copy(update={"features": features})
    state = dict(np.load(run_dir / "checkpoint.npz", allow_pickle=True))
    model = ERGPIS.from_state(job.gpis, np.random.default_rng(job.seed), state)
    radius = calibration_in_use(job, logging.getLogger(__name__)).tip_radius_mm
    surface = measured_surface(model, job, radius)
    scatter = model.contact_scatter()
    contacts, misfit, _ = contact_evidence(model, radius, scatter, job.surface.free_space_margin_mm)
    rec = Reconstruction(
        surface, model.surface_errors(surface.centres, scatter), {}, None, contacts, misfit
    )
    return measure_features(job, rec, rules=rules)
