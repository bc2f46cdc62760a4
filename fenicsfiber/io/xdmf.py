"""XDMF time series for ParaView: displacement (P1) and, on request, DG0 Cauchy stress."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from dolfinx import fem, io

from fenicsfiber.analysis.stress import max_principal


class FieldWriter:
    """Writes u (µm) each converged step; σ (kPa) and its max principal value per cell."""

    def __init__(self, path: Path, problem, with_stress: bool):
        self.problem = problem
        domain = problem.domain
        self._file = io.XDMFFile(domain.comm, str(path), "w")
        self._file.write_mesh(domain)
        self._stress = self._principal = None
        if with_stress:
            self._stress = fem.Function(fem.functionspace(domain, ("DG", 0, (3, 3))), name="cauchy_stress_kPa")
            self._principal = fem.Function(fem.functionspace(domain, ("DG", 0)), name="max_principal_stress_kPa")

    def write(self, t: float, cell_stress: np.ndarray | None = None) -> None:
        self._file.write_function(self.problem.u, t)
        if self._stress is not None and cell_stress is not None:
            n = len(cell_stress)
            self._stress.x.array.reshape(-1, 9)[:n] = cell_stress.reshape(n, 9)
            self._principal.x.array[:n] = max_principal(cell_stress)
            for f in (self._stress, self._principal):
                f.x.scatter_forward()
                self._file.write_function(f, t)

    def write_cell_fields(self, t: float, fields: dict) -> None:
        """DG0 fields on the owned cells: name -> (cells, …) array (scalar or 3-vector)."""
        domain = self.problem.domain
        for name, values in fields.items():
            shape = () if values.ndim == 1 else (values.shape[1],)
            f = fem.Function(fem.functionspace(domain, ("DG", 0, shape) if shape else ("DG", 0)), name=name)
            f.x.array.reshape(len(f.x.array) // max(1, int(np.prod(shape))), -1)[:len(values)] = \
                values.reshape(len(values), -1)
            f.x.scatter_forward()
            self._file.write_function(f, t)

    def close(self) -> None:
        self._file.close()
