"""Fabric in physical units, and its conversion to per-element values that give the same continuum cloth at
any resolution.

A :class:`Material` gives the areal density [kg/m^2], the membrane's tensile stiffness ``S`` [N/m] (uniaxial,
along a grid direction, lateral strain held: the ``C11`` of the sheet) and shear stiffness ``G`` [N/m], its
flexural rigidity ``B`` [N m] (what the cantilever of ASTM D1388 and the KES-FB2 instrument measure), and a
stiffness-proportional (Rayleigh) damping time ``beta`` [s]: every elastic force ``-K x`` comes with the damping
force ``-beta K v``, so the damping ratio of a mode of frequency ``w`` is ``beta w / 2`` at any resolution.

The conversion (derivations in the README, "Materials"):

- Mass: lumped, each triangle's ``density * area`` shared equally by its three vertices (grids and meshes).
- Grid cloths: structural springs along the grid lines and shear springs along both cell diagonals, each
  spring's ``ke`` independent of the spacing ``h``. Under a homogeneous strain the energy per area is
  ``1/2 (ke_stretch + ke_shear) eps^2`` in uniaxial strain and ``1/2 ke_shear gamma^2`` in shear, so
  ``ke_shear = G`` and ``ke_stretch = S - G`` (which needs ``S >= G``: fabrics have ``G`` a few percent of
  ``S``). No bend springs: bending is the quadratic operator of :mod:`cloth_warp.bending`.
- Mesh cloths: an orthotropic triangle membrane (``cloth_warp.membrane``, ``kernels/membrane.py``): each triangle's
  energy ``A/2 eps^T D eps`` with ``eps`` the warp's and the weft's stretch and the shear (``|f1| - 1``,
  ``|f2| - 1``, ``f1 . f2`` of its deformation gradient) and ``D = [[S, G, 0], [G, S, 0], [0, 0, G]]``, the grid
  springs' continuum, in the triangle's warp (its UVs' u direction, else world x projected on it) and weft
  directions: tensile stiffness ``S`` and shear stiffness ``G`` exactly, on any triangulation. Its edges are listed
  as springs without stiffness: the solvers' topology and the strain bounds' edges.
- Damping: ``kd = beta * ke`` for every spring and the membrane's moduli, ``beta * B`` for bending.

Presets: only where a published measurement backs every number (``docs/fabric_data.md`` has the sources, the
conversions and how far each value can be trusted). A preset with a quantity that has no source (denim's
tensile and shear stiffness, silk's stiffnesses) must have it given explicitly.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .errors import SceneError

# name -> (density kg/m^2, tensile N/m, shear N/m, bending N m), None where no published source; the source of
# each row in PRESET_SOURCES, the conversions in docs/fabric_data.md. KES-FB values: tensile stiffness is the
# secant to the 490 N/m test load (490.33 N/m / EMT), shear G [gf/cm/deg] * 0.980665 N/m * 180/pi per radian,
# bending B [gf cm^2/cm] * 9.80665e-5 N m.
PRESETS: dict[str, tuple] = {
    # Ramaiah et al., KES-FB, Table 3: 100 % cotton plain-woven shirting (fabric C).
    "cotton": (0.1252, 7.38e3, 29.2, 2.65e-6),
    # Ramaiah et al., fabric D: 100 % cotton plain-woven suiting.
    "cotton_suiting": (0.2460, 7.79e3, 88.8, 1.22e-5),
    # Ramaiah et al., fabric A: 100 % cotton single jersey (a knit: k_500 overstates small-strain stiffness).
    "jersey": (0.1255, 2.36e3, 26.4, 6.47e-7),
    # Kim & Son 2006 (KES-FB): 100 % polyester ultra-fine filament woven, mean of warp and weft.
    "polyester": (0.1551, 2.14e4, 57.6, 4.53e-6),
    # Kim & Son 2006: 100 % wool woven, mean of warp and weft.
    "wool": (0.1812, 7.19e3, 32.9, 5.16e-6),
    # Haghighat et al. 2012 (FAST): finished cotton twill denim, mean of warp and weft bending; no tensile or
    # shear source.
    "denim": (0.398, None, None, 1.064e-4),
    # Clyde, Teran, Tamstorf 2017, Table 2: silk charmeuse; density only.
    "silk": (0.0830, None, None, None),
}
PRESET_SOURCES = {
    "cotton": "Ramaiah et al., KES-FB, fabric C",
    "cotton_suiting": "Ramaiah et al., KES-FB, fabric D",
    "jersey": "Ramaiah et al., KES-FB, fabric A",
    "polyester": "Kim & Son 2006, KES-FB",
    "wool": "Kim & Son 2006, KES-FB",
    "denim": "Haghighat et al. 2012, FAST",
    "silk": "Clyde, Teran, Tamstorf 2017, Table 2",
}
_FIELDS = ("density", "stretch_stiffness", "shear_stiffness", "bending_stiffness")


def _positive(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
        raise SceneError(name, f"must be a number > 0, got {value!r}")
    return float(value)


@dataclass(kw_only=True)
class Material:
    """A fabric in physical units (SI), the same at any resolution. ``preset`` fills the fields it has a
    published value for; a field given explicitly overrides the preset."""

    preset: str | None = None
    """A named fabric (``PRESETS``): "cotton", "cotton_suiting", "jersey", "polyester", "wool", "denim", "silk"."""
    density: float | None = None
    """Areal density [kg/m^2]."""
    stretch_stiffness: float | None = None
    """Tensile (membrane) stiffness [N/m]: uniaxial strain along a grid direction, lateral strain held."""
    shear_stiffness: float | None = None
    """In-plane shear stiffness [N/m] (per radian of shear strain)."""
    bending_stiffness: float | None = None
    """Flexural rigidity [N m] (bending moment per width per curvature)."""
    damping: float = 0.0
    """Stiffness-proportional (Rayleigh) damping time [s]: damping force ``-damping * K v``."""

    def __post_init__(self):
        if self.preset is not None:
            if self.preset not in PRESETS:
                names = ", ".join(PRESETS)
                raise SceneError("preset", f"unknown fabric {self.preset!r}; presets: {names}")
            for name, value in zip(_FIELDS, PRESETS[self.preset], strict=True):
                if getattr(self, name) is None and value is not None:
                    setattr(self, name, value)
        missing = [name for name in _FIELDS if getattr(self, name) is None]
        if len(missing) == 1:
            (name,) = missing
            why = f"preset {self.preset!r} has no published value for it" if self.preset else "it is required"
            raise SceneError(name, f"missing: {why}; give {name} explicitly")
        if missing:  # all at once: one run per missing value was the alternative
            why = f"preset {self.preset!r} has no published value for them" if self.preset else "they are required"
            raise SceneError("", f"missing {', '.join(missing)}: {why}; give them explicitly")
        for name in _FIELDS:
            setattr(self, name, _positive(name, getattr(self, name)))
        d = self.damping
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not np.isfinite(d) or d < 0:
            raise SceneError("damping", f"must be a finite number >= 0, got {d!r}")
        self.damping = float(self.damping)
        if self.shear_stiffness > self.stretch_stiffness:
            raise SceneError(
                "shear_stiffness",
                f"{self.shear_stiffness:g} N/m exceeds stretch_stiffness {self.stretch_stiffness:g} N/m: a grid of "
                "springs cannot have more shear than tensile stiffness",
            )

    def replace(self, **changes) -> Material:
        """A copy with some fields changed (and checked again)."""
        return dataclasses.replace(self, **changes)


def lumped_masses(vertices: np.ndarray, faces: np.ndarray, density: float) -> np.ndarray:
    """Particle masses [kg]: each triangle's ``density * area`` shared equally by its three vertices."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    mass = np.zeros(len(v))
    for k in range(3):
        np.add.at(mass, f[:, k], density * area / 3.0)
    return mass


def grid_spring_stiffness(material: Material) -> tuple[float, float]:
    """``(ke_stretch, ke_shear)`` [N/m] of a grid cloth's springs for ``material``."""
    return material.stretch_stiffness - material.shear_stiffness, material.shear_stiffness


# What each material slot's stiffness is made of: ke = factor * modulus, the modulus one of these.
TENSION, SHEAR_MODULUS, MEMBRANE, NONE = 0, 1, 2, 3


def slot_stiffness(material, moduli: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """The stiffness [N/m] of each material slot: ``factor * modulus`` (tension ``S - G``, shear ``G``, the
    membrane's ``S``, or none)."""
    tension, shear = grid_spring_stiffness(material)
    values = np.array([tension, shear, material.stretch_stiffness, 0.0])
    return factors * values[moduli]
