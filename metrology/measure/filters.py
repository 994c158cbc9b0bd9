"""Profile filters for form (ISO 12181-2 roundness; the filter of ISO 16610-21).

A roundness profile is filtered with the Gaussian weighting function of ISO 16610-21 on the
closed profile: s(θ) = exp(-π (θ / (α λc))²) / (α λc), α = √(ln 2 / π), with the cut-off λc =
2π / UPR (undulations per revolution; ISO 12181-2's default choice for a CMM is 50 UPR, λc =
7.2°). The Gaussian passes 50 % of an undulation at the cut-off and removes the probe's noise of
shorter wavelength; form measured through it is smaller than the raw profile's peak-to-valley by
about the noise. A tactile cell's points are not evenly spaced in angle, so each filtered value
is the weighting function's normalised average of its neighbours (a Nadaraya-Watson smoother,
which on an even sampling is the standard's discrete convolution).
"""

from __future__ import annotations

import numpy as np

ALPHA = float(np.sqrt(np.log(2.0) / np.pi))  # ISO 16610-21: 50 % transmission at the cut-off
REACH = 4.0  # neighbours within this many of the Gaussian's σ count (exp(-8): 3e-4)
CHUNK = 512  # rows of the weight matrix at a time


def gaussian_closed_profile(angles_rad, values, upr: float) -> np.ndarray:
    """A closed profile's values (n,) at angles (n,) rad, filtered with the Gaussian of cut-off
    λc = 2π / upr (undulations per revolution); upr <= 0 returns them unfiltered."""
    a = np.mod(np.asarray(angles_rad, dtype=np.float64), 2 * np.pi)
    v = np.asarray(values, dtype=np.float64)
    if a.shape != v.shape or a.ndim != 1:
        raise ValueError(f"angles and values must be (n,) alike (got {a.shape} and {v.shape})")
    if upr <= 0 or len(v) < 2:
        return v.copy()
    cutoff = 2 * np.pi / upr
    sigma = ALPHA * cutoff / np.sqrt(2 * np.pi)  # exp(-π (θ/(α λc))²) = exp(-θ² / 2σ²)
    out = np.empty_like(v)
    for start in range(0, len(v), CHUNK):
        rows = a[start : start + CHUNK, None]
        d = np.abs(rows - a[None, :])
        d = np.minimum(d, 2 * np.pi - d)  # round the closed profile
        w = np.where(d <= REACH * sigma, np.exp(-0.5 * (d / sigma) ** 2), 0.0)
        out[start : start + CHUNK] = (w @ v) / w.sum(axis=1)
    return out


def filtered_section(xy, centre, upr: float) -> np.ndarray:
    """A section's points (n, 2) mm with their radial distances from centre (2,) filtered as a
    closed profile (`gaussian_closed_profile`): the points a filtered form is fitted to."""
    p = np.asarray(xy, dtype=np.float64)
    d = p - np.asarray(centre, dtype=np.float64)
    r = np.linalg.norm(d, axis=1)
    angles = np.arctan2(d[:, 1], d[:, 0])
    rf = gaussian_closed_profile(angles, r, upr)
    return np.asarray(centre) + (rf / np.maximum(r, 1e-12))[:, None] * d
