"""A closed box: Inamuro walls on all four faces, the top wall (lid) sliding along +x.

Used by tests/test_mass.py to measure the drift of the total fluid mass in a domain that no
fluid can leave. The side walls own the corner nodes (the fluid core's rule), so the lid's
velocity jumps to zero at the two top corners.
"""

from dataclasses import dataclass

from taichi_lbmdem.scene import Face, Scene, Wall


@dataclass
class Params:
    nx: int = 33  # nodes along x, walls included
    ny: int = 33  # nodes along y, walls included
    tau: float = 0.8  # relaxation time of the shear stress (nu = (tau - 1/2)/3)
    collision: str = "bgk"  # collision operator: bgk (the paper's), trt or mrt (README, "Collision operators")
    lid: float = 0.05  # lid speed along +x [lattice units]; 0 gives a box at rest
    steps: int = 10000
    output_every: int = 1000


def build(p: Params) -> Scene:
    walls = {Face.LEFT: Wall(), Face.RIGHT: Wall(), Face.BOTTOM: Wall(), Face.TOP: Wall((p.lid, 0.0))}
    return Scene("closed_box", p.nx, p.ny, p.tau, steps=p.steps, collision=p.collision, walls=walls,
                 output_every=p.output_every)
