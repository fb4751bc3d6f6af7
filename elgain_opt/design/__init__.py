"""Stage 5, design (CasADi NLP with IPOPT): gains from a performance specification, certified
and validated.

Calling the package runs its job: ``elgain_opt.design(spec)`` is
:func:`elgain_opt.design.gain_design.design`.
"""

from .._stage import stage_package

stage_package(__name__, {"GainDesign": "result", "design": "gain_design",
                         "PerformanceSpec": "spec"}, entry_point="design")
