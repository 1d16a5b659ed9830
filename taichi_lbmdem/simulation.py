"""A running simulation: the scene's model and state, and read-outs for diagnostics."""

from __future__ import annotations

import numpy as np

from .fluid import FluidModel
from .lattice import CS2
from .scene import Scene


class Simulation:
    """Owns the fluid model (static) and state (dynamic) built from a :class:`Scene`.

    Read-outs (NumPy, float64) are computed on demand and cached until the next step.
    """

    def __init__(self, scene: Scene):
        scene.validate()
        self.scene = scene
        self.model = FluidModel(scene.fluid)
        self.state = self.model.make_state(scene.initial_density, scene.initial_velocity)
        self.nx, self.ny = self.model.nx, self.model.ny
        self._cache: dict = {}
        self._fluid_mask = self.model.fluid_mask()

    @property
    def step_count(self) -> int:
        return self.state.steps_done

    def advance(self, n: int) -> None:
        step = self.model.step
        for _ in range(n):
            step(self.state)
        self._cache.clear()

    # -- read-outs -------------------------------------------------------------------
    def _moments(self):
        if "moments" not in self._cache:
            self.model.compute_moments(self.state)
            drho = self.state.drho.to_numpy().astype(np.float64)
            u = self.state.velocity.to_numpy().astype(np.float64)
            self._cache["moments"] = (drho, u)
        return self._cache["moments"]

    def density(self) -> np.ndarray:
        """rho at every node (nx, ny); solid nodes read 1."""
        drho, _ = self._moments()
        return 1.0 + drho

    def velocity(self) -> np.ndarray:
        """u at every node (nx, ny, 2); zero at solid nodes."""
        return self._moments()[1]

    def pressure(self) -> np.ndarray:
        return self.density() * CS2

    @property
    def fluid_mask(self) -> np.ndarray:
        return self._fluid_mask

    def mass(self) -> float:
        """Total fluid mass: sum of rho over non-solid nodes, accumulated in float64."""
        if "mass" not in self._cache:
            g = self.state.f.to_numpy()[self.state.parity]
            self._cache["mass"] = float(self._fluid_mask.sum() + g.sum(axis=0, dtype=np.float64)[self._fluid_mask].sum())
        return self._cache["mass"]

    def kinetic_energy(self) -> float:
        """Sum over fluid nodes of rho |u|^2 / 2 (lattice units, per unit depth)."""
        rho, u = self.density(), self.velocity()
        return float(0.5 * (rho * (u**2).sum(axis=-1))[self._fluid_mask].sum())

    def max_speed(self) -> float:
        return float(np.sqrt((self.velocity() ** 2).sum(axis=-1)).max())

    def min_density(self) -> float:
        return float(self.density()[self._fluid_mask].min())
