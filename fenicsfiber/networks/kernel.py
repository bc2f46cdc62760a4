"""numba kernels: equilibrium of one network for a given F, and its stress and tangent.

Per network the unknowns are the interior node positions (nondimensional).  The
energy U = Σ_f ∫ T dl is minimised by Newton's method with safeguards for floppy
(ball-joint, connectivity-3) networks:

- the exact Hessian where it is positive semidefinite (quadratic convergence near a
  stable equilibrium); where it is not (compressed fibers), the Hessian without the
  compressed fibers' negative geometric stiffness, which is positive semidefinite —
  except near an equilibrium (residual ≤ 1e-2 max |T|) that still has a few unstable
  (buckling) modes, where the exact indefinite Newton step is taken when it halves
  the residual (the modified Hessian converges only linearly there);
- where the Hessian is indefinite and the modified steps stall (a cut-back line search,
  or every 10th such step: past a limit point they slide downhill in full steps without
  end), a step along the exact Hessian's direction of most negative curvature, from its
  indefinite LDLᵀ factor, with an energy line search (buckled Delaunay networks under
  compression: 20 steps instead of a failure after 15 000);
- pivots of the LDLᵀ factor below MECHANISM_PIVOT of their diagonal are dropped, so
  steps have no component along zero-energy and soft (quartic) modes, where the
  equilibrium is not unique (the tangent drops only exact ones, EXACT_PIVOT);
- an Armijo backtracking line search on the energy change, summed fiber by fiber as
  ∫ T dl with each Δl computed from the step itself (U_new − U_old cancels near
  convergence, and so does l₁ − l₀);
- a converged state whose exact Hessian has a negative pivot beyond SADDLE_PIVOT of its
  diagonal (its LDLᵀ inertia, from the factor the tangent needs anyway) is a saddle: the
  solver steps along its most negative curvature and converges again (counted);
- optionally springs (``tether`` × EfAf) from the interior nodes to F X, which make
  the floppy problem well posed; as ``fallback_tether`` only for a last retry, whose
  result is reported as REGULARISED.

Convergence: max |interior force| ≤ max(atol·EfAf·max(|E|, 1e-6), 2.2e-14·EfAf/L_min) +
rtol·max |fiber force| (forces vanish with the strain E, so a fixed floor would accept
nearly affine guesses near F = I; the second term is the residual's round-off), or, with stress_rtol > 0, a full exact Newton step that would move the
network stress by less than stress_rtol: floppy growth networks creep along
near-mechanisms for hundreds of steps after their stress has stopped moving.
The tangent comes from static condensation (condensation.py), reusing the last Newton factorisation
when that was a full exact step of negligible length; the interior sensitivity dx/dF
is also the predictor for the next F.  Tried and measured worse here:
Levenberg–Marquardt shifts, |D| (saddle-free) steps, minimal-shift steps, and a
permanent tether (it dominates the stress of floppy networks at small strain).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fenicsfiber.networks.condensation import stress_and_tangent
from fenicsfiber.networks.energy_terms import (
    FIBER_STATE,
    add_tether,
    assemble,
    energy_change,
    positions,
    residual_max,
    strain_size,
    stress_change,
)
from fenicsfiber.networks.sparse_ldl import factorise as _factorise, factorise_from as _factorise_from
from fenicsfiber.networks.sparse_ldl import resume_indefinite as _resume_indefinite, solve as _solve
from fenicsfiber.networks.sparse_ldl import solve_upper_unit as _solve_upper_unit


#: Return codes of ``solve_network``; REGULARISED: converged only with the fallback tether.
CONVERGED, NOT_CONVERGED, NON_FINITE, REGULARISED = 0, 1, 2, 3


@njit(cache=True)
def _stress_converged(pos, step, node_dof, fibers, state, stress_rtol, floor):
    """The stress is converged when the full exact Newton step would change it by less
    than stress_rtol: the residual left then lies along near-mechanisms, which carry no
    stress (and along which the equilibrium is not unique)."""
    if stress_rtol <= 0.0:
        return False
    change, total = stress_change(pos, step, node_dof, fibers, state)
    return change <= stress_rtol * total + floor


@njit(cache=True)
def solve_network(F, X, node_dof, fibers, L, fiber_map, colptr, rowidx, rowptr, rowcol, rowoff,
                  EfAf, B, inv_a2, rtol, atol, stress_rtol, tether, max_it, x_int, want_sensitivity, sens, tau, dtau,
                  want_tangent, face, dface):
    """Equilibrate one network at F (x_int in/out); fill τ = Jσ (kPa) and, if asked,
    dτ/dF (81 values, [i, j, k, l] = ∂τ_ij/∂F_kl) and the sensitivity dx_int/dF; where
    ``face`` (9) and ``dface`` (81 or 0) are not empty, the boundary forces per face pair
    and their derivative (``condensation.stress_and_tangent``).

    Each step: exact Newton where the Hessian is positive semidefinite, else the
    modified (compressed-fiber geometric stiffness dropped) one; no step component
    along dropped (zero) pivots; backtracking until the fiber-wise energy change meets Armijo."""
    ndof = len(colptr) - 1
    nnz = len(rowidx)
    pos = np.empty((X.shape[0], 3))
    trial = np.empty((X.shape[0], 3))
    g = np.empty(ndof)
    A = np.empty(nnz)
    A_mod = np.empty(nnz)
    Lv = np.empty(nnz)
    forces = np.empty(ndof)  # residual_max's scratch
    state = np.empty((fibers.shape[0], FIBER_STATE))  # the fiber states at the last assembly
    signs = np.zeros(ndof)
    step = np.empty(ndof)
    x_try = np.empty(ndof)
    drop_tol = MECHANISM_PIVOT if tether == 0.0 else EXACT_PIVOT
    reusable = False
    exact = False
    t = 0.0
    positions(F, X, node_dof, x_int, pos)
    # the absolute tolerances scale with the strain: near F = I every force does, and a
    # fixed floor would accept a nearly affine guess as converged (stress noise of
    # atol/|E| relative, which stalls the macro Newton on its first load steps)
    force_floor = max(atol * EfAf * max(strain_size(F), STRAIN_FLOOR), ROUNDOFF_FLOOR * EfAf / L.min())
    kt = tether * EfAf
    it = 0
    code = NOT_CONVERGED
    res = np.inf
    escapes = 0
    while True:  # re-entered after a saddle escape
        while True:
            tmax = assemble(pos, fibers, L, EfAf, B, node_dof, fiber_map, g, A, A_mod, state)
            add_tether(pos, X, node_dof, F, kt, g, A, A_mod, colptr)
            res = 0.0
            for i in range(ndof):
                res = max(res, abs(g[i]))
            if not np.isfinite(res):
                code = NON_FINITE
                break
            if res <= force_floor + rtol * tmax:
                code = CONVERGED
                break
            if it >= max_it:
                break
            Lv[:] = A
            stopped_at = _factorise_from(colptr, rowidx, rowptr, rowcol, rowoff, Lv, signs, drop_tol, False, 0)
            exact = stopped_at < 0
            # an indefinite A is factorised on from the node where the attempt stopped (the
            # same factor as from the start), and at most once per iteration
            indefinite = False
            if not exact and it > 0 and (t <= STALLED_STEP or it % CURVATURE_EVERY == 0):
                # indefinite and cut back, or indefinite for CURVATURE_EVERY steps: past a limit
                # point (buckling) the modified-Hessian steps know nothing of the unstable
                # direction and crawl downhill; step along the most negative curvature instead
                _resume_indefinite(colptr, rowidx, rowptr, rowcol, rowoff, Lv, A, signs, drop_tol, stopped_at)
                indefinite = True
                if _negative_curvature_step(pos, X, F, kt, g, A, colptr, rowidx, Lv, signs, node_dof, fibers, L,
                                            EfAf, B, step, x_try):
                    _take_step(F, X, node_dof, x_int, step, x_try, pos, trial)
                    it += 1
                    t = 1.0
                    reusable = False
                    continue
            if not exact and res <= SADDLE_SWITCH * tmax:
                # near an equilibrium that still has a few unstable (buckling) modes, the
                # modified Hessian converges only linearly: try the exact, indefinite Newton
                # step and take it when it halves the force residual
                if not indefinite:
                    _resume_indefinite(colptr, rowidx, rowptr, rowcol, rowoff, Lv, A, signs, drop_tol, stopped_at)
                for i in range(ndof):
                    step[i] = -g[i]
                _solve(colptr, rowidx, Lv, signs, step)
                if _stress_converged(pos, step, node_dof, fibers, state, stress_rtol, force_floor):
                    code = CONVERGED
                    reusable = True
                    break
                for i in range(ndof):
                    x_try[i] = x_int[i] + step[i]
                positions(F, X, node_dof, x_try, trial)
                r_try = residual_max(trial, X, F, kt, fibers, L, EfAf, B, node_dof, forces)
                if r_try <= 0.5 * res:  # False for NaN
                    x_int[:] = x_try
                    pos[:] = trial
                    it += 1
                    reusable = False  # the step may be long along near-mechanisms
                    continue
            if not exact:
                Lv[:] = A_mod
                _factorise(colptr, rowidx, rowptr, rowcol, rowoff, Lv, signs, drop_tol, True)
            for i in range(ndof):
                step[i] = -g[i]
            _solve(colptr, rowidx, Lv, signs, step)
            slope = 0.0
            for i in range(ndof):
                slope += g[i] * step[i]
            if exact and _stress_converged(pos, step, node_dof, fibers, state, stress_rtol, force_floor):
                code = CONVERGED
                reusable = True  # Lv is the exact factorisation at this very state
                break
            if not slope < 0.0:  # no descent left along this factorisation: steepest descent
                for i in range(ndof):
                    step[i] = -g[i] / (abs(A_mod[colptr[i]]) + 1e-300)
                slope = 0.0
                for i in range(ndof):
                    slope += g[i] * step[i]
            t = 1.0
            for _ in range(40):
                for i in range(ndof):
                    x_try[i] = t * step[i]
                dU, size = energy_change(pos, x_try, X, node_dof, fibers, L, EfAf, B, F, kt)
                if np.isfinite(dU) and (dU <= 1e-4 * t * slope or (t == 1.0 and abs(dU) <= 1e-13 * size)):
                    break  # Armijo, or a full step whose energy change is below round-off
                t *= 0.5
            for i in range(ndof):
                x_try[i] = x_int[i] + t * step[i]
            positions(F, X, node_dof, x_try, trial)
            x_int[:] = x_try
            pos[:] = trial
            it += 1
            moved = 0.0
            for i in range(ndof):
                moved = max(moved, abs(step[i]))
            # the factorisation before a full exact step serves the tangent only when the
            # step was tiny: near-mechanism components make "converged" steps long
            reusable = exact and t == 1.0 and moved <= REUSE_STEP
        if code != CONVERGED:
            break
        # the inertia of the exact Hessian at the accepted state (its factor also serves
        # the tangent): a saddle beyond SADDLE_PIVOT is not an equilibrium to keep, a lower
        # minimum lies along its negative curvature
        if not (reusable and drop_tol == EXACT_PIVOT):
            Lv[:] = A
            _factorise(colptr, rowidx, rowptr, rowcol, rowoff, Lv, signs, EXACT_PIVOT, True)
        saddle = False
        for j in range(ndof):
            if signs[j] < 0.0 and Lv[colptr[j]] ** 2 > SADDLE_PIVOT * abs(A[colptr[j]]):
                saddle = True
                break
        if not saddle or escapes >= MAX_SADDLE_ESCAPES or it >= max_it:
            break
        if not _negative_curvature_step(pos, X, F, kt, g, A, colptr, rowidx, Lv, signs, node_dof, fibers, L,
                                        EfAf, B, step, x_try):
            break  # no lower energy along it within the step: a saddle as flat as round-off
        _take_step(F, X, node_dof, x_int, step, x_try, pos, trial)
        it += 1
        escapes += 1
        t = 1.0
        reusable = False
        code = NOT_CONVERGED
    # converged only by way of the saddle check, so Lv is its factor: the exact Hessian at
    # the converged state, or after a full exact Newton step of negligible length the
    # factorisation of that step (off by O(last step)).  The tangent keeps every soft
    # mode: only exact mechanisms are dropped
    stress_and_tangent(pos, X, node_dof, fibers, state, inv_a2, kt, colptr, rowidx, Lv, signs,
                       tau, dtau, face, dface, sens, code == CONVERGED and want_tangent,
                       code == CONVERGED and want_sensitivity)
    return code, it, res, escapes


@njit(cache=True)
def _take_step(F, X, node_dof, x_int, step, x_try, pos, trial):
    """x_int += step, with the node positions ``pos`` to match (``x_try``, ``trial``: scratch)."""
    for i in range(len(x_int)):
        x_try[i] = x_int[i] + step[i]
    positions(F, X, node_dof, x_try, trial)
    x_int[:] = x_try
    pos[:] = trial


@njit(cache=True)
def _negative_curvature_step(pos, X, F, kt, g, A, colptr, rowidx, Lv, signs, node_dof, fibers, L, EfAf, B,
                             step, trial_step):
    """With Lv = L̃ S L̃ᵀ the indefinite factorisation of the exact Hessian A: among the
    negative pivots j, d = L̃⁻ᵀ e_j (dᵀ A d = −1) with the most negative Rayleigh quotient
    −1/|d|², oriented downhill, and a step along it that lowers the energy by at least
    1e-4 of the quadratic model's decrease.  True (and ``step``) if one was found."""
    ndof = len(colptr) - 1
    best = 0.0
    count = 0
    for j in range(ndof):
        if signs[j] >= 0.0 or count >= CURVATURE_CANDIDATES:
            continue
        count += 1
        trial_step[:] = 0.0
        trial_step[j] = 1.0
        _solve_upper_unit(colptr, rowidx, Lv, signs, trial_step, j)
        norm2 = 0.0
        for i in range(ndof):
            norm2 += trial_step[i] * trial_step[i]
        if norm2 > 0.0 and 1.0 / norm2 > best:
            best = 1.0 / norm2
            step[:] = trial_step
    if best == 0.0:
        return False
    largest = 0.0
    slope = 0.0
    for i in range(ndof):
        largest = max(largest, abs(step[i]))
        slope += g[i] * step[i]
    scale = CURVATURE_STEP / largest * (-1.0 if slope > 0.0 else 1.0)
    for i in range(ndof):
        step[i] *= scale  # the largest node move is CURVATURE_STEP, downhill
    slope *= scale
    curvature = -scale * scale  # dᵀ A d of the scaled direction
    a = 1.0
    for _ in range(30):
        for i in range(ndof):
            trial_step[i] = a * step[i]
        dU, _ = energy_change(pos, trial_step, X, node_dof, fibers, L, EfAf, B, F, kt)
        if np.isfinite(dU) and dU <= 1e-4 * (a * slope + 0.5 * a * a * curvature):
            step[:] = trial_step
            return True
        a *= 0.5
    return False


#: LDLᵀ pivots below this fraction of their diagonal are dropped as mechanisms (the
#: step has no component along them).  Floppy growth networks at equilibrium have 25–80
#: exact zero modes; near it these are soft (quartic-energy) modes with tiny pivots, along
#: which full Newton steps overshoot.  Measured on the growth shear ramp (48 networks,
#: γ 0 → 0.3): 1e-6 against 1e-11 gave mean 19.0 steps against 22.9, max 252 against
#: 703, no network needing the fallback tether (2 did), 3.0 against 3.7 ms per solve,
#: stress within 5e-8 median (4e-5 max) of each other.  A tether's own pivots are ~1e-8
#: of the diagonal, so tethered solves keep the strict threshold, and so does the
#: tangent: dropping soft modes there made it inconsistent (the growth shear scene's
#: macro Newton stalled at 1.6e-8 against its 1e-9 tolerance).
MECHANISM_PIVOT = 1e-6
EXACT_PIVOT = 1e-11


#: Below this strain the absolute tolerance stops shrinking (force round-off ~1e-16·EfAf).
STRAIN_FLOOR = 1e-6

#: The residual's round-off floor, × EfAf / (shortest fiber, RVE units): a fiber force is
#: EfAf·E with E from positions of size ~1, so it carries ~ε·EfAf/L of round-off, summed over
#: a node's fibers. Below it a network cannot converge at any strain: measured, Delaunay
#: networks with fibers clipped at the faces (short fibers) failed by the hundred at the
#: first load step's strain (~1e-7 far from the FA) without this floor.
ROUNDOFF_FLOOR = 1e2 * 2.220446049250313e-16


#: Largest last step (nondimensional) after which its factorisation is reused for the tangent.
REUSE_STEP = 1e-8


#: The exact indefinite Newton step is tried once max |residual| ≤ this × max |T|.
SADDLE_SWITCH = 1e-2

#: A modified-Hessian line search cut back to this step or less (or every
#: CURVATURE_EVERY-th step with an indefinite Hessian) means the network is stuck at a
#: limit point: the next step follows negative curvature.
STALLED_STEP = 0.125
CURVATURE_EVERY = 10

#: A converged state whose exact Hessian has a negative pivot beyond this fraction of its
#: diagonal is a saddle, not an equilibrium to keep: the solver steps along the most
#: negative curvature and converges again, at most MAX_SADDLE_ESCAPES times (counted and
#: reported).  Measured case: a growth network in compression 0.9 accepted at a saddle
#: with two eigenvalues −1.3e-7 of the largest; the minimum below it differs in stress
#: by 1.8e-3.  Pivots within EXACT_PIVOT..SADDLE_PIVOT are round-off-flat and accepted.
SADDLE_PIVOT = 1e-8
MAX_SADDLE_ESCAPES = 5

#: Negative pivots tried for the direction of most negative curvature, and the largest
#: node move (nondimensional) of that step before its line search.
CURVATURE_CANDIDATES = 16
CURVATURE_STEP = 0.1
