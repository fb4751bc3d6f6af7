"""Stage 4, simulate: references and disturbances, controllers, the compiled closed-loop
horizon of the nonlinear model, Monte Carlo and the paper's reproduction.

Calling the package runs its job: ``elgain_opt.simulate(model, gains, ...)`` is
:func:`elgain_opt.simulate.horizon.simulate`.
"""

from .._stage import stage_package

stage_package(__name__, {"SimulationResult": "horizon", "simulate": "horizon"},
              entry_point="simulate")
