"""Differentiable sensitivity studies and calibration (docs/sensitivity.md).

* :mod:`~jwet.sensitivity.equilibrium`: the relaxed grain equilibrium as a root of the
  force balance, with its implicit derivative (``jax.lax.custom_root``), dense or
  block-Jacobi preconditioned matrix-free (GMRES) solves, and the pack's measures
  (φ, P, τ_max) at it.
* :mod:`~jwet.sensitivity.events`: breakpoint times and P_inj(t) of a rigid-pack run on a
  window of fixed event sequence, and the pores' entry pressures, as smooth functions of
  (θ, γ, η_inv, η_def, Q).
* :mod:`~jwet.sensitivity.calibrate`: recovering θ from a synthetic P_inj(t) with optax.
* :mod:`~jwet.sensitivity.calibrate_material`: recovering G and μ together from the creep
  (pressure and displacement field) of a loaded pack after a friction drop, with optax.
* :mod:`~jwet.sensitivity.outcomes`: breakthrough outcomes of whole runs and their
  finite-difference elasticities (the event sequence changes over a run).
* :mod:`~jwet.sensitivity.examples`: the small loaded pack of the tests and the notebook.
"""
