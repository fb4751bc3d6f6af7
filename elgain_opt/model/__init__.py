"""Stage 1, the model (SymPy only): Euler-Lagrange models (3.1), their properties (3.3)-(3.5)
and the Lyapunov objects of Section 4.

Nothing here imports CasADi; :meth:`EulerLagrangeModel.numeric` reaches the numeric stage
through the interface of :mod:`elgain_opt.model.backend`.
"""

from .._stage import stage_package

stage_package(__name__, {"EulerLagrangeModel": "euler_lagrange", "load_model": "load"})
