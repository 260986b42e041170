"""pfemdem-fenicsx: coupled PFEM-DEM fluid-granular flows with free surfaces on FEniCSx.

The method is that of Leysens et al. (2025), "A coupled PFEM-DEM model for fluid-granular flows
with free surface dynamics applied to landslides". Equation numbers in docstrings refer to it.
"""

from importlib.metadata import PackageNotFoundError, version

try:  # The dolfinx-solver wheels must be imported before mpi4py, petsc4py and dolfinx.
    import dolfinx_solver  # noqa: F401
except ImportError:  # dolfinx from apt or conda: nothing to order.
    pass

try:
    __version__ = version("pfemdem-fenicsx")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
