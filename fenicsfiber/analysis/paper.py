"""The paper's published numbers (docs/model.md §5): for comparison only, never fitted to."""

#: Shear-fit target (γ, τ in Pa) of 2 mg/mL fibrin, shared by all three models.
SHEAR_TARGET = ((0.1, 26.5), (0.2, 56.1), (0.3, 92.8), (0.4, 142.4), (0.5, 213.4))

#: Table 2: FA displacement (µm) and principal stress (Pa), mean and SD, by thickness (µm).
TABLE2 = {
    "continuum": {
        10: {"u": (1.7, 0.1), "s": (266, 119)}, 30: {"u": (2.0, 0.2), "s": (278, 124)},
        50: {"u": (2.1, 0.2), "s": (277, 122)}, 200: {"u": (2.1, 0.2), "s": (275, 121)},
    },
    "growth": {
        10: {"u": (2.9, 0.2), "s": (366, 204)}, 30: {"u": (3.9, 0.2), "s": (420, 206)},
        50: {"u": (4.2, 0.2), "s": (444, 191)}, 200: {"u": (4.5, 0.2), "s": (445, 175)},
    },
    "delaunay": {
        10: {"u": (2.1, 0.1), "s": (368, 199)}, 30: {"u": (2.5, 0.1), "s": (385, 190)},
        50: {"u": (2.6, 0.1), "s": (387, 192)}, 200: {"u": (2.7, 0.1), "s": (391, 183)},
    },
}

#: Table 3: u_inf, h_crit (µm).
TABLE3 = {"continuum": (2.27, 1.66), "delaunay": (2.85, 2.45), "growth": (4.82, 5.39)}

#: Depth (µm) where |u| drops below 0.9 µm, for h = 10, 30, 50 µm.
DEPTH_09 = {"growth": {10: 5.0, 30: 17.5, 50: 30.0}, "delaunay": {10: 3.1, 30: 5.0, 50: 5.0}}


def table2(model: str, thickness: float):
    """(u mean, u SD, stress mean, stress SD) for a paper thickness, else None."""
    row = TABLE2.get(model, {}).get(int(thickness)) if float(thickness).is_integer() else None
    return None if row is None else (*row["u"], *row["s"])

#: Mean Δα over the 25 top elements from x = 0 to 15 µm, for h = 10, 30, 50 µm.
DELTA_ALPHA_TOP = {"growth": {10: 0.35, 30: 0.39, 50: 0.40}, "delaunay": {10: 0.32, 30: 0.35, 50: 0.36}}

#: Depth (µm) reached by elements with Δα > 0.1 ("~10, 30, 40 µm" growth, "~10 µm" Delaunay).
DEPTH_DELTA_ALPHA = {"growth": {10: 10.0, 30: 30.0, 50: 40.0}, "delaunay": {10: 10.0, 30: 10.0, 50: 10.0}}


def at_thickness(table: dict, model: str, thickness: float):
    """A per-thickness paper value (``DEPTH_09``, ``DELTA_ALPHA_TOP``, …) or None."""
    return table.get(model, {}).get(int(thickness)) if float(thickness).is_integer() else None


def displacement_rise(model: str, thin: float = 50.0, thick: float = 200.0):
    """The paper's rise of the mean FA displacement from ``thin`` to ``thick`` (Table 2;
    the text quotes 7.1 % growth, 3.8 % Delaunay, 0 continuum for 50 → 200 µm), or None."""
    a, b = table2(model, thin), table2(model, thick)
    return None if a is None or b is None else b[0] / a[0] - 1.0


def stiffness_ratio(model: str, thickness: float):
    """The paper's K_eff(h)/K_eff(10) = ū(10)/ū(h) from Table 2 (docs/model.md §4), or None."""
    here, ref = table2(model, thickness), table2(model, 10.0)
    return None if here is None or ref is None else ref[0] / here[0]


#: Table 1: material parameters (Pa; Ef·Af was lost from the paper's text: None).
TABLE1 = {"continuum": {"C10": 130.0, "C20": 120.0, "C30": 125.0, "nu": 0.49},
          "growth": {"EfAf": None, "B": 0.2, "G": 10.0, "nu": 0.49},
          "delaunay": {"EfAf": None, "B": 3.0, "G": 10.0, "nu": 0.49}}

#: §3.4, Figs 8–9: fiber forces (nN) at step 55 in the h = 10 µm gel, networks A (outside
#: the FA under the inner cell region) and B (just inside the FA's inner boundary); None
#: where the text does not say.
FIBER_FORCES = {
    "growth": {"A": {"tension_fraction": 0.75, "compression_fraction": 0.22, "force_mean": 0.10, "force_sd": 0.35,
                     "force_max": 2.01, "force_min": -2.14},
               "B": {"tension_fraction": 0.78, "compression_fraction": 0.21, "force_mean": 0.28, "force_sd": 0.59,
                     "force_max": 2.57, "force_min": -2.57}},
    "delaunay": {"A": {"tension_fraction": None, "compression_fraction": 0.54, "force_mean": -0.05, "force_sd": 0.35,
                       "force_max": 0.88, "force_min": -0.81},
                 "B": {"tension_fraction": None, "compression_fraction": 0.49, "force_mean": 0.10, "force_sd": 0.60,
                       "force_max": 2.20, "force_min": -0.96}},
}

#: §3.3, Fig. 7: mean α over the 25 top elements from x = 0 to 15 µm, for h = 10, 30, 50 µm.
ALPHA_TOP = {"growth": {10: 0.50, 30: 0.53, 50: 0.54}, "delaunay": {10: 0.41, 30: 0.44, 50: 0.44}}
