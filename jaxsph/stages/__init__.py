"""The right-hand side's stages, one physical contribution per module (chosen at trace time by
``physics.make_rhs`` from what the scene declares; see :data:`jaxsph.physics.STAGES`).

Each stage module gives ``active(cfg) -> bool`` and ``make(cfg) -> stage`` with
``stage(params, state, nbrs, rates: StageRates) -> StageRates``: it reads the state and what
earlier stages shared, and adds its rates keyed by phase name. A stage's SPH pair loops are
passes of the pair layer (``jaxsph.pairs``).
"""
from .common import (BodyLoads, DemRates, FLUID_PHASES, Rates, RigidRates, SOLID_PHASES, SolidRates,  # noqa: F401
                     StageRates, assemble, make_pressure, make_solid_pressure)
