"""Gaussian process implicit surfaces: exact incremental GPs and ER-GPIS."""

from metrology.gpis.ergpis import ERGPIS, ProbeQuery, SurfaceMesh, SurfacePoints
from metrology.gpis.gp import ExactGP, GPError, resolve_device
from metrology.gpis.kernels import KERNELS, Kernel, make_kernel

__all__ = ["ERGPIS", "ExactGP", "GPError", "KERNELS", "Kernel", "ProbeQuery", "SurfaceMesh", "SurfacePoints", "make_kernel",
           "resolve_device"]
