"""Gaussian process implicit surfaces: exact incremental GPs, the scalable inducing-point GP,
ER-GPIS, S_recon extraction and the surface's uncertainty."""

from metrology.gpis.extraction import SurfaceMesh, SurfacePoints
from metrology.gpis.friction import FrictionMap, strokes
from metrology.gpis.gp import ExactGP, GaussianProcess, GPError, resolve_device
from metrology.gpis.inducing import InducingGP
from metrology.gpis.kernels import KERNELS, Kernel, make_kernel
from metrology.gpis.model import ERGPIS, GrowingIndex, ProbeQuery
from metrology.gpis.uncertainty import ContactScatter, PosteriorErrors

__all__ = [
    "FrictionMap",
    "strokes",
    "ERGPIS",
    "KERNELS",
    "ContactScatter",
    "ExactGP",
    "GPError",
    "GaussianProcess",
    "GrowingIndex",
    "InducingGP",
    "Kernel",
    "PosteriorErrors",
    "ProbeQuery",
    "SurfaceMesh",
    "SurfacePoints",
    "make_kernel",
    "resolve_device",
]
