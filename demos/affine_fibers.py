"""The affine limit of the fiber networks, as a plug-in microscale model (µm, nN, kPa).

Every fiber of an isotropic network stretches with the macro F (no interior crosslink
relaxes): a fiber of direction n has stretch λ = |F n| and carries the package's
exponential force F_f(λ) (``fenicsfiber.networks.fiber_law``, docs/model.md §3).  The
network's volume-averaged stress (docs/model.md §3, with every fiber's end moving affinely and
the RVE side a = sqrt(L̂ A_f / φ)) is then

    τ = J σ = (φ / A_f) ⟨λ F_f(λ) m ⊗ m⟩,   m = F n / λ,

the average over fiber length, here over ``directions`` equal-length directions spread
evenly over the sphere (a Fibonacci lattice on the half sphere: n and −n are one fiber).
At small strain it is isotropic with shear modulus G = φ Ef·Af / (15 A_f).  The discrete
networks relax their interior nodes, so at equal Ef·Af they are softer than this bound;
fitted to the same shear curve, their Ef·Af is larger.

    .venv/bin/fenicsfiber fit demos/affine_shear.toml --parameter EfAf
    .venv/bin/fenicsfiber sweep demos/affine_traction.toml
"""

# mpi4py before dolfinx/petsc4py, or libmpi is not found
from mpi4py import MPI  # noqa: F401

import numpy as np

from fenicsfiber.networks.fiber_law import FiberParameters, fiber_force, fiber_stiffness
from fenicsfiber.materials.microscale import MicroscaleModelBase, PointReport


def sphere_directions(count: int) -> np.ndarray:
    """``count`` unit vectors of the upper half sphere, spread evenly (Fibonacci lattice:
    equal areas in z, golden-angle steps in azimuth), (count, 3)."""
    z = 1.0 - (np.arange(count) + 0.5) / count  # z in (0, 1): equal areas of the half sphere
    azimuth = np.arange(count) * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(azimuth), r * np.sin(azimuth), z])


class AffineFibers(MicroscaleModelBase):
    """τ(F) and dτ/dF of the affine fiber network at ``points`` Gauss points.  No state:
    ``committed_fields`` is empty (a ``RestartableModel`` all the same: checkpoints of
    its runs hold u alone)."""

    def __init__(self, points: int, fibers: FiberParameters, directions: int):
        super().__init__(points)
        self.fibers = fibers
        self.n = sphere_directions(directions)
        self.scale = fibers.volume_fraction / fibers.fiber_area / directions  # φ / A_f, per direction

    def evaluate(self, F):
        # in chunks of points: the (points, 9, directions) work arrays stay below ~40 MB
        chunk = max(1, 2**19 // len(self.n))
        parts = [self._evaluate(F[start:start + chunk]) for start in range(0, len(F), chunk)]
        tau = np.concatenate([t for t, _ in parts]) if parts else np.zeros((0, 3, 3))
        dtau = np.concatenate([d for _, d in parts]) if parts else np.zeros((0, 3, 3, 3, 3))
        # no boundary term: every fiber follows F, so the stress at the RVE boundary is the
        # averaged one (s = σ) and Q = 0 (docs/model.md §3), PointReport's None
        return tau, dtau, PointReport(np.ones(self.points, np.int64))

    def _evaluate(self, F):
        EfAf, B = self.fibers.EfAf, self.fibers.B
        a = F @ self.n.T  # F n, (points, 3, directions)
        stretch = np.linalg.norm(a, axis=1)
        force = fiber_force(stretch, EfAf, B)
        h = force / stretch  # τ = c Σ_d h(λ) (F n) ⊗ (F n)
        tau = self.scale * (a * h[:, None, :]) @ np.swapaxes(a, 1, 2)
        # dλ/dF_kl = (F n)_k n_l / λ, d(F n)_i/dF_kl = δ_ik n_l
        p, d = stretch.shape
        dh = (fiber_stiffness(stretch, EfAf, B) * stretch - force) / stretch**3  # h'(λ) / λ
        w = (a[:, :, None, :] * a[:, None, :, :]).reshape(p, 9, d) * dh[:, None, :]  # h'/λ (F n)_i (F n)_j
        # Σ_d w (F n)_k n_l, one product with the fixed directions per k
        dtau = np.stack([(w * a[:, None, k, :]) @ self.n for k in range(3)], axis=2).reshape(p, 3, 3, 3, 3)
        M = (a * h[:, None, :]) @ self.n  # Σ_d h (F n)_j n_l
        I = np.eye(3)
        dtau += np.einsum("ik,pjl->pijkl", I, M) + np.einsum("jk,pil->pijkl", I, M)
        dtau *= self.scale
        return tau, dtau

    def committed_fields(self):
        return {}

    def restore_fields(self, fields):
        pass


def affine_fibers(points, EfAf: float, B: float, volume_fraction: float, fiber_radius: float,
                  directions: int = 200) -> AffineFibers:
    """The model at this rank's Gauss points (what a scene's ``microscale.model`` names);
    the fiber parameters as in a fiber model's ``[fibers]``, checked alike."""
    if isinstance(directions, bool) or not isinstance(directions, int) or directions < 6:
        raise ValueError(f"directions must be an integer >= 6, got {directions!r}")
    return AffineFibers(points.count, FiberParameters(EfAf, B, volume_fraction, fiber_radius), directions)
