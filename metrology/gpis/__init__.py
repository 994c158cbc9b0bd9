"""Gaussian process implicit surfaces: exact incremental GPs and ER-GPIS."""

from metrology.gpis.ergpis import ERGPIS, ProbeQuery, SurfacePoints
from metrology.gpis.gp import ExactGP, GPError, resolve_device
from metrology.gpis.kernels import KERNELS, Kernel, make_kernel

__all__ = ["ERGPIS", "ExactGP", "GPError", "KERNELS", "Kernel", "ProbeQuery", "SurfacePoints", "make_kernel",
           "resolve_device"]
