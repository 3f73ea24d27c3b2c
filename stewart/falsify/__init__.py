"""Where the paper's universal claims break: signed margins, and worst-case searches over them.

The paper claims, for *every* x0 in the ball |x0| <= mu and *every* wind w in the set V of eq. (2),
that the compensated loop of Section VI stabilizes the platform and that observer (14) identifies
the perturbation (eq. (17)). A claim becomes a signed *margin* of one run: positive when it holds,
with room; negative when it fails. The searches here minimize a margin over the ball (and over V)
with an optimizer that asks for a whole population at once, and each population is one call of
:func:`stewart.ensemble.simulate_ensemble`, so a search costs what its simulations cost.

Margins (:func:`margins`), for a run to 2T (twice the claim's horizon, so that a slow converger is
not mistaken for a failure):

* *stabilization*: ``log10(BLOWUP / peak)`` when the run stays below ``BLOWUP``, with ``peak`` the
  largest |x_i| or |xhat_i| over the run (``kind="peak"``, what every search uses; ``kind="final"``
  takes |x(2T)|_inf instead); when it diverges at t_d, ``-(1 - t_d / 2T)``, in (-1, 0]: the earlier,
  the worse.
* *identification*: ``log10(id_tol / e)`` with e the largest identification error of observer (14)
  over the steady window (T/2, T) of eq. (17); a run that diverges gets ``DIVERGED_ID`` plus its
  stabilization margin, below any run that does not.
* *physical* (beside the divergence test, on the mechanism, ``plant="nonlinear"``): the least
  physical slack of the run (1 at rest, 0 at a limit of :class:`~stewart.parameters.PhysicalLimits`:
  the tilt, a vertex at the base plane, a leg force); past a limit at t, ``-(1 - t / 2T)``.

Every search takes a claim set-up (:class:`ClaimSetup`: model, plant, gains, T, dt, wind,
compensation, claim, executor), or builds one from the same keywords, and its result keeps it.

Searches: :func:`worst_initial_condition` (x0 in the ball, CMA-ES from a first population that follows
the plant's structure, :func:`structure_directions`), :func:`worst_wind` (x0 and a wind that lies in V
by construction, jointly), :func:`failure_radius` (the smallest diverging radius along given directions, batched bisection),
:func:`basin` (failing fraction of uniform samples with a Clopper-Pearson interval) and
:func:`recheck` (a counterexample rerun at dt/2, with the implicit scheme, on the nonlinear plant). A
search publishes an upper bound (a failing run); a basin or a safe radius is evidence, not a proof.
"""
from .claims import CLAIMS, DIVERGED_ID, ID_TOL, MARGIN_KINDS, ball_point, margins, structure_directions, wind_in_V
from .setup import ClaimSetup, claim_setup
from .harness import Search, side_by_side
from .searches import (CHECK_RTOL, FailureRadius, failure_radius, smallest_failure_radius, worst_initial_condition,
                       worst_wind)
from .evidence import (Basin, LongerHorizon, PerturbationRate, Profile, Recheck, SafeRadius, Slice, Verdict, basin,
                       largest_safe_radius, longer_horizon, margin_profile, margin_slice, perturbation_rate, recheck)

__all__ = ["CLAIMS", "MARGIN_KINDS", "DIVERGED_ID", "ID_TOL", "ClaimSetup", "claim_setup", "Search", "Basin",
           "SafeRadius", "Slice", "margins", "ball_point", "wind_in_V", "structure_directions", "worst_initial_condition",
           "worst_wind", "failure_radius", "smallest_failure_radius", "FailureRadius", "CHECK_RTOL", "Profile",
           "margin_profile", "basin", "longer_horizon", "LongerHorizon", "largest_safe_radius", "margin_slice",
           "perturbation_rate", "PerturbationRate", "recheck", "Recheck", "Verdict", "side_by_side"]
