"""nanoscan: high-speed nanopositioning control.

Stage models, FRF identification, H-infinity design, raster-scan simulation,
noise analysis and C deployment, after Yong, Liu & Moheimani (the paper in
``shared/seed``). Submodules are imported on use so ``import nanoscan`` stays fast.
"""
__version__ = "0.1.0"

__all__ = ["__version__"]
