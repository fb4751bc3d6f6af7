"""Stage 3, certify (numpy, cvxpy + Clarabel): Theorem 1 and 2 quantities, SDP certificates,
their exact rational re-check and sound peak bounds.

Calling the package runs its job: ``elgain_opt.certify(gains, model)`` is
:func:`elgain_opt.certify.certificate.certify`.
"""

from .._stage import stage_package

stage_package(__name__, {"Certificate": "certificate", "certify": "certificate"},
              entry_point="certify")
