"""The stored design as python-control objects (optional extra: ``pip install dea-ic[control]``).

:func:`control_models` gives, at a frozen displacement y:

* ``closed_loop``: the continuous frozen closed loop (15) + (18) from the force f to the
  performance output z, the system whose H-infinity norm the certificate bounds by lambda (24);
* ``sampled_loop``: the loop that runs, sampled at the control rate -- the controller at T_c with
  its zero-order hold and computation delay, the amplifier lag, the plant by exact ZOH, f held over
  each control period (:func:`dea_ic_cli.design.loop.build_loop`, loop 'sampled', the certificate's
  "sampled-data loop"); discrete, ``dt`` = T_c;
* ``controller``: the interaction controller as a discrete ``StateSpace`` at T_c, frozen at y,
  without its clamp (the linear part of :func:`dea_ic_cli.sim.stages.controller_step`):
  states [x_s, x_i1, x_i2 (msd), q_1 .. q_d (delay line)], inputs [y (mm), v (mm/s), f (N),
  y0* (mm)], output the applied u (kV^2).

They are built from the design's own model code (the same functions the verification uses), from
the spec text and K alone, so a generated module needs no results file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

CONTROLLER_INPUTS = ("y_mm", "v_mm_per_s", "f_N", "y0_star_mm")


def _control():
    try:
        import control
    except ImportError:  # pragma: no cover - the test environment has it
        from ..errors import UsageError

        raise UsageError("python-control is not installed: pip install 'dea-ic[control]'") from None
    return control


@dataclass(frozen=True)
class ControlModels:
    """python-control models of a design frozen at ``y_mm`` (see the module notes).

    Attributes
    ----------
    y_mm : float
    closed_loop : control.StateSpace
        Continuous, f (N) -> z (N), states x_a = [x_s, x_i..., x1, x2, x3].
    sampled_loop : control.StateSpace
        Discrete (dt = T_c), held f (N) -> z (N) at the control samples.
    controller : control.StateSpace
        Discrete (dt = T_c), [y, v, f, y0*] -> applied u (kV^2), unclamped.
    control_period_s : float
        T_c, the ``dt`` of the discrete models.
    """

    y_mm: float
    closed_loop: Any
    sampled_loop: Any
    controller: Any
    control_period_s: float


def controller_state_space(K, profile, y_mm: float, Tc_s: float, delay_samples: int):
    """(A, B, C, D) of the controller of :func:`dea_ic_cli.sim.stages.controller_step` without the
    clamp, frozen at ``y_mm`` (k*(y) of a static profile taken there)."""
    from ..sim.setup import profile_zoh

    K = np.asarray(K, dtype=float).ravel()
    n_i = profile.n_i
    d = int(delay_samples)
    n = 1 + n_i + d
    A = np.zeros((n, n))
    B = np.zeros((n, 4))
    C = np.zeros((1, n))
    D = np.zeros((1, 4))
    # u_c = -K_s x_s - K_i x_i - K_y y - K_v v  (18)
    c_u = np.zeros(n)
    d_u = np.zeros(4)
    c_u[0] = -K[0]
    c_u[1:1 + n_i] = -K[1:1 + n_i]
    d_u[0], d_u[1] = -K[-2], -K[-1]
    # x_s+ = x_s + T_c (y - y*)  (11), (12)
    A[0, 0] = 1.0
    B[0, 0] = Tc_s
    if n_i:
        A[0, 1] = -Tc_s  # y* = x_i1 (10)
        Ad, Bfd, Byd = profile_zoh(profile, Tc_s)
        A[1:3, 1:3] = Ad
        B[1:3, 2] = Bfd
        B[1:3, 3] = Byd
    else:
        k = float(profile.k_star(np.array([y_mm]))[0])
        B[0, 2] = Tc_s / k  # y* = y0* - f / k*(y)  (9)
        B[0, 3] = -Tc_s
    if d == 0:
        C[0], D[0] = c_u, d_u
    else:
        q0 = 1 + n_i
        A[q0] = c_u  # q_1+ = u_c
        B[q0] = d_u
        for j in range(1, d):
            A[q0 + j, q0 + j - 1] = 1.0
        C[0, q0 + d - 1] = 1.0  # applied u = u_c of d samples ago
    return A, B, C, D


def models_from_spec_text(spec_text: str, K, y_mm: float) -> ControlModels:
    """:class:`ControlModels` of gain ``K`` for the spec ``spec_text`` at ``y_mm``."""
    from ..design.loop import SAMPLED, LoopSettings, build_loop
    from ..design.synthesis import model_from_spec
    from ..model.augmented import build_augmented
    from ..spec import parse_spec

    ct = _control()
    loaded = parse_spec(spec_text)
    spec = loaded.spec
    plant, profile, shaping = model_from_spec(loaded)
    K = np.asarray(K, dtype=float).ravel()
    y = np.array([float(y_mm)])
    aug = build_augmented(plant, profile, shaping, y)
    A_cl, B_f, C_z, D_f = aug.closed_loop(K)  # (15) + (18)
    cont = ct.ss(A_cl[0], B_f[0][:, None], C_z[0][None, :], np.array([[D_f[0]]]),
                 inputs=["f_N"], outputs=["z_N"], states=list(aug.state_names), name="closed_loop")
    settings = LoopSettings.from_spec(spec)
    lm = build_loop(plant, plant, profile, shaping, K, y, settings, loop=SAMPLED)
    A, Bf, Cz, Dz = lm.force_channel()
    samp = ct.ss(A[0], Bf[0], Cz[0], Dz[0], dt=lm.period_s, inputs=["f_N"], outputs=["z_N"],
                 states=list(lm.names), name="sampled_loop")
    Ac, Bc, Cc, Dc = controller_state_space(K, profile, float(y_mm), settings.Tc_s, settings.control_delay_samples)
    names = ["x_s"] + (["x_i1", "x_i2"] if profile.n_i else []) + [f"q{j + 1}" for j in range(settings.control_delay_samples)]
    ctrl = ct.ss(Ac, Bc, Cc, Dc, dt=settings.Tc_s, inputs=list(CONTROLLER_INPUTS), outputs=["u_kV2"], states=names,
                 name="controller")
    return ControlModels(y_mm=float(y_mm), closed_loop=cont, sampled_loop=samp, controller=ctrl,
                         control_period_s=settings.Tc_s)


def control_models(design_file: str | Path | Any, y_mm: float) -> ControlModels:
    """python-control models of a stored design at ``y_mm``.

    Parameters
    ----------
    design_file : path of a design.h5, or a :class:`~dea_ic_cli.io.hdf5.DesignFile`
    y_mm : float
        Frozen displacement (inside the design domain for the certificate to speak of it).
    """
    from ..errors import NumericalError
    from ..io.hdf5 import DesignFile, read_design

    df = design_file if isinstance(design_file, DesignFile) else read_design(design_file)
    if not df.design.designed or df.design.K is None:
        raise NumericalError(f"{df.path}: design status {df.design.status}: no designed K")
    return models_from_spec_text(df.spec.text, df.design.K, y_mm)


GENERATED_MODULE = "dea_ic_control.py"


def module_text(d: dict[str, Any], spec_text: str, K) -> str:
    """A generated Python module that rebuilds :class:`ControlModels` of this design at any y."""
    K = [float(k).hex() for k in np.asarray(K, dtype=float).ravel()]
    lo, hi = d["design"]["y_domain_mm"]["value"]
    return f'''"""python-control models of the dea-ic design of experiment {d["experiment"]!r} (generated by dea-ic
{d["dea_ic_version"]} export; do not edit).

    import dea_ic_control as m
    models = m.models(2.0)          # frozen at y = 2.0 mm
    models.closed_loop              # continuous f -> z, (15) + (18)
    models.sampled_loop             # discrete at T_c: the loop with ZOH, delay and amplifier
    models.controller               # discrete at T_c: [y, v, f, y0*] -> u, unclamped

Needs dea-ic with its python-control extra (pip install 'dea-ic[control]'): the plant model is
rebuilt from the spec text below with dea-ic's own model code.
design sha256 {d["provenance"]["design_sha256"]}
"""

from dea_ic_cli.export.control_models import models_from_spec_text

DESIGN_SHA256 = {d["provenance"]["design_sha256"]!r}
Y_DOMAIN_MM = ({float(lo)!r}, {float(hi)!r})
K = [float.fromhex(x) for x in {K!r}]
SPEC_TEXT = {spec_text!r}


def models(y_mm):
    """The closed loops and the controller at y_mm (see the module notes)."""
    return models_from_spec_text(SPEC_TEXT, K, y_mm)
'''
