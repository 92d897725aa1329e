"""Plant uncertainty: a box of plant parameters, its sample, and the plants at the sample points.

The spec's ``uncertainty`` section (parsed and validated in :mod:`dea_ic_cli.spec`) gives ranges on
physical parameters of the reference plant (``parameters``) or scale factors on the functions of
an identified plant (``identified_scale``, plus ``parameters: {m_g: ...}``).  Verification runs its
loop checks over the dense grid times a sample of that box:

- the vertices of the box: all 2^P of them when 2^P <= ``max_vertices``, otherwise a seeded
  random subset of ``max_vertices`` distinct vertices that always holds the all-low and the
  all-high corner;
- ``samples`` space-filling points (a Latin hypercube, ``scipy.stats.qmc``, seeded).

This is a sample: a loop verified on it is verified on those plants, not proven for the box.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ..declare import declared
from .plant import IdentifiedPlant, Plant, ReferencePlant

SCALED_FUNCTIONS = ("a21", "a22", "a23", "a31", "a33", "b21", "Ce_nF", "Re_kohm")
"""Functions of an identified plant that ``identified_scale`` may scale."""


@dataclass(frozen=True)
class ParameterBox:
    """The uncertain parameters and their ranges.

    Attributes
    ----------
    names : tuple of str
        Parameter names; 'scale:<function>' for an identified function's scale factor.
    lo, hi, nominal : (P,)
    """

    names: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    nominal: np.ndarray

    @property
    def size(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class PlantSample:
    """Sample points of a box (axis 0 = sample, axis 1 = parameter) and how each was drawn."""

    box: ParameterBox
    values: np.ndarray
    kinds: tuple[str, ...]

    @property
    def size(self) -> int:
        return self.values.shape[0]

    def describe(self, j: int) -> str:
        """'C10_MPa = 0.153, E_v_MPa = 0.33 (vertex)' for sample j."""
        vals = ", ".join(f"{n} = {v:.4g}" for n, v in zip(self.box.names, self.values[j]))
        return f"{vals} ({self.kinds[j]})"


def box_from_spec(spec) -> ParameterBox | None:
    """The box declared by ``spec.uncertainty`` (None when the section declares no range)."""
    u = spec.uncertainty
    items = list(u.parameters) + [(f"scale:{n}", lo, hi) for n, lo, hi in u.identified_scale]
    if not items:
        return None
    names, lo, hi, nom = [], [], [], []
    ps = spec.plant
    for name, a, b in items:
        if name.startswith("scale:"):
            nominal = 1.0
        else:
            nominal = float(getattr(ps.reference if ps.kind == "reference" else ps.identified, name))
        names.append(name)
        lo.append(a)
        hi.append(b)
        nom.append(nominal)
    return ParameterBox(tuple(names), np.array(lo, float), np.array(hi, float), np.array(nom, float))


def sample_box(box: ParameterBox, n_samples: int, max_vertices: int, seed: int) -> PlantSample:
    """Vertices (all, or a bounded seeded subset) plus a Latin hypercube of ``n_samples`` points."""
    P = box.size
    rng = np.random.default_rng(seed)
    n_all = 2**P if P < 63 else np.inf
    if n_all <= max_vertices:
        bits = ((np.arange(int(n_all))[:, None] >> np.arange(P)[None, :]) & 1).astype(float)
    else:
        chosen = {0, int(2**P - 1)} if max_vertices >= 2 else {0}
        while len(chosen) < max_vertices:
            chosen.add(int(rng.integers(0, 2**min(P, 62))) if P <= 62 else int(rng.integers(0, 2**62)))
        bits = ((np.array(sorted(chosen))[:, None] >> np.arange(P)[None, :]) & 1).astype(float)
        bits = bits[:max_vertices]
    pts = [bits]
    kinds = ["vertex"] * bits.shape[0]
    if n_samples > 0:
        from scipy.stats import qmc  # here: scipy.stats takes 0.4 s to import, and most commands never sample

        lhs = qmc.LatinHypercube(d=P, seed=rng).random(n_samples)
        pts.append(lhs)
        kinds += ["space-filling"] * n_samples
    unit = np.concatenate(pts, axis=0)
    values = box.lo[None, :] + unit * (box.hi - box.lo)[None, :]
    return PlantSample(box, values, tuple(kinds))


@dataclass(frozen=True)
class ScaledPlant(Plant):
    """An identified plant with its functions scaled by constant factors (and its own mass)."""

    base: IdentifiedPlant
    scales: tuple[tuple[str, float], ...]
    m_g: float
    kind: ClassVar[str] = "identified"

    @property
    def m_kg(self) -> float:  # type: ignore[override]
        return self.m_g * 1e-3

    def _s(self, name: str) -> float:
        return dict(self.scales).get(name, 1.0)

    def a21(self, y):
        return self._s("a21") * self.base.a21(y)

    def a22(self, y):
        return self._s("a22") * self.base.a22(y)

    def a23(self, y):
        return self._s("a23") * self.base.a23(y)

    def a31(self, y):
        return self._s("a31") * self.base.a31(y)

    def a33(self, y):
        return self._s("a33") * self.base.a33(y)

    def b21(self, y):
        return self._s("b21") * self.base.b21(y)

    def Ce_nF(self, y):
        return self._s("Ce_nF") * self.base.Ce_nF(y)

    def Re_kohm(self, y):
        return self._s("Re_kohm") * self.base.Re_kohm(y)


def plant_at(nominal: Plant, box: ParameterBox, values: np.ndarray) -> Plant:
    """The plant with the box's parameters set to ``values`` (P,), all others nominal."""
    pars = {n: float(v) for n, v in zip(box.names, values)}
    if isinstance(nominal, ReferencePlant):
        return dataclasses.replace(nominal, **pars)
    if isinstance(nominal, IdentifiedPlant):
        scales = tuple((n.split(":", 1)[1], v) for n, v in pars.items() if n.startswith("scale:"))
        return ScaledPlant(nominal, scales, pars.get("m_g", nominal.m_g))
    raise TypeError(f"no uncertainty model for a {type(nominal).__name__}")


def spearman(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rank correlation of each column of x (S, P) with v (S,); inf in v ranks highest, NaN where a
    column or v is constant."""
    def ranks(a):
        order = np.argsort(a, axis=0, kind="stable")
        r = np.empty_like(order, dtype=float)
        np.put_along_axis(r, order, np.arange(a.shape[0], dtype=float)[:, None] if a.ndim == 2
                          else np.arange(a.shape[0], dtype=float), axis=0)
        return r
    vv = np.where(np.isnan(v), -np.inf, v)
    rv = ranks(vv)
    rx = ranks(x)
    rv = rv - rv.mean()
    rx = rx - rx.mean(axis=0)
    den = np.sqrt((rx**2).sum(axis=0) * (rv**2).sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (rx * rv[:, None]).sum(axis=0) / den, np.nan)


# ---------------------------------------------------------------------------------------------
# The force window of the whole box (what ``dea-ic statics`` prints for a robust spec)
# ---------------------------------------------------------------------------------------------
WINDOW_EDGE_TOL_N = 1e-9
"""Two window edges this close are the same edge (they come from brentq at xtol = 1e-12 in y)."""


def intersect_windows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The intersection of two sets of force intervals (k, 2) and (m, 2), as sorted intervals."""
    out = []
    for a0, a1 in np.asarray(a, dtype=float).reshape(-1, 2):
        for b0, b1 in np.asarray(b, dtype=float).reshape(-1, 2):
            lo, hi = max(a0, b0), min(a1, b1)
            if hi > lo:
                out.append((lo, hi))
    return np.array(sorted(out), dtype=float).reshape(-1, 2)


@dataclass(frozen=True)
class BoxWindows:
    """The force windows that every plant of a sample of the box can hold on the desired profile.

    Each plant's windows are :func:`~dea_ic_cli.model.statics.force_windows` (the desired point
    y*(f) between its static curves at the two voltages); the box's are their intersection over
    the nominal plant and every sampled plant.  Row 0 of ``labels`` / ``values`` is the nominal plant,
    row j + 1 sample j (axis 0 = plant, axis 1 = parameter of ``names``).
    """

    names: tuple[str, ...] = field(metadata=declared("-", "the uncertain parameters (axis 1 of values)"))
    values: np.ndarray = field(metadata=declared(
        "per parameter", "parameter values of each plant, axis 0 = plant (0 = nominal, then the sample)",
        shape="(S + 1, P)"))
    labels: tuple[str, ...] = field(metadata=declared("-", "'nominal', 'vertex' or 'space-filling' per plant"))
    v_kV: tuple[float, float] = field(metadata=declared("kV", "voltages of the lower and upper static curve"))
    windows_N: np.ndarray = field(metadata=declared(
        "N", "intervals (f_lo, f_hi) every plant can hold, axis 0 = window", "(2), (9)", shape="(n_w, 2)"))
    binding_lo: tuple[int, ...] = field(metadata=declared(
        "-", "per window, the plant (row of values) whose own window sets its lower end"))
    binding_hi: tuple[int, ...] = field(metadata=declared(
        "-", "per window, the plant whose own window sets its upper end"))
    per_plant_N: tuple[np.ndarray, ...] = field(metadata=declared(
        "N", "each plant's own windows (n_j, 2), in the order of values", "(2), (9)"))
    tied_lo: tuple[int, ...] = field(default=(), metadata=declared(
        "-", "per window, how many other plants have the same lower end (within WINDOW_EDGE_TOL_N)"))
    tied_hi: tuple[int, ...] = field(default=(), metadata=declared(
        "-", "per window, how many other plants have the same upper end"))

    def describe(self, j: int) -> str:
        """'C10_MPa = 0.153, E_v_MPa = 0.33 (vertex)' for plant row j."""
        vals = ", ".join(f"{n} = {v:.4g}" for n, v in zip(self.names, self.values[j]))
        return f"{vals} ({self.labels[j]})"

    def covers(self, f_lo_N: float, f_hi_N: float) -> bool:
        """Whether one window holds every force of [f_lo, f_hi]."""
        return any(a <= f_lo_N and f_hi_N <= b for a, b in self.windows_N)


def box_force_windows(nominal: Plant, samples: PlantSample, profile, v_lo_kV: float, v_hi_kV: float,
                      y_range_mm: tuple[float, float]) -> BoxWindows:
    """:class:`BoxWindows` of the nominal plant and every plant of ``samples`` between the static
    curves at ``v_lo_kV`` and ``v_hi_kV`` (Fig. 3 for each plant, Eqs. (1), (2), (9)).

    A force outside the returned windows is outside the window of at least one of these plants
    (the one named as binding the nearest edge); a force inside is inside every plant's window.
    Like the verification, this holds for the sampled plants, not for the box between them.
    """
    from .statics import force_windows

    box = samples.box
    values = np.vstack([box.nominal[None, :], samples.values])
    labels = ("nominal",) + tuple(samples.kinds)
    plants = [nominal] + [plant_at(nominal, box, v) for v in samples.values]
    per = tuple(force_windows(p, profile, v_lo_kV, v_hi_kV, y_range_mm) for p in plants)
    common = per[0]
    for w in per[1:]:
        common = intersect_windows(common, w)
    lo_j, hi_j, tie_lo, tie_hi = [], [], [], []
    for a, b in common:
        lows, highs = [], []
        for w in per:  # the interval of each plant that holds this window (one does: it is an intersection)
            k = int(np.flatnonzero((w[:, 0] <= a + WINDOW_EDGE_TOL_N) & (w[:, 1] >= b - WINDOW_EDGE_TOL_N))[0])
            lows.append(w[k, 0])
            highs.append(w[k, 1])
        lo_j.append(int(np.argmax(lows)))
        hi_j.append(int(np.argmin(highs)))
        tie_lo.append(int(np.count_nonzero(np.abs(np.array(lows) - a) <= WINDOW_EDGE_TOL_N)) - 1)
        tie_hi.append(int(np.count_nonzero(np.abs(np.array(highs) - b) <= WINDOW_EDGE_TOL_N)) - 1)
    return BoxWindows(box.names, values, labels, (float(v_lo_kV), float(v_hi_kV)), common, tuple(lo_j), tuple(hi_j),
                      per, tuple(tie_lo), tuple(tie_hi))


@dataclass(frozen=True)
class BoxStatics:
    """The force windows of a box between 0 V and v_max (ideal mode) and between the usable
    voltages (V_p, v_max - V_p) the self-sensing probe leaves to the rig (:func:`box_force_windows`)."""

    ideal: BoxWindows = field(metadata=declared("-", "windows between the 0 V and v_max static curves"))
    usable: BoxWindows = field(metadata=declared("-", "windows between the V_p and v_max - V_p static curves"))


def box_statics(nominal: Plant, samples: PlantSample, profile, v_max_kV: float, probe_kV: float,
                y_range_mm: tuple[float, float]) -> BoxStatics:
    """:class:`BoxStatics` over ``samples`` (the verification's sample of the box)."""
    return BoxStatics(box_force_windows(nominal, samples, profile, 0.0, v_max_kV, y_range_mm),
                      box_force_windows(nominal, samples, profile, probe_kV, v_max_kV - probe_kV, y_range_mm))
