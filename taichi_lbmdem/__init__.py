"""taichi_lbmdem: 2D resolved particle-fluid simulation, lattice Boltzmann (D2Q9) coupled with DEM.

Importing the package does not initialise Taichi: the CLI (``python -m taichi_lbmdem``) or
:func:`taichi_lbmdem.runtime.init` does, once per process. Scene files import from
:mod:`taichi_lbmdem.scene`.
"""

__version__ = "0.1.0"
