"""Sign study: why 3 of the 13 free Eq 3 entries of our quasi-steady model differ from Eq 26.

For each candidate configuration, the script builds the model (oidviz.aero), trims it (or
not), linearises, and prints the 13 free entries of the Eq 3 structure with the number whose
sign agrees with the paper's Eq 26 (``oidviz.plants.drosophila_hydei``). A ``*`` marks an
entry whose sign differs. Then it prints three measurements that explain the differences:

1. Z_u against u0 (and its split into the stroke-plane-normal and in-plane parts);
2. M_Phi against the pitch moment left at the linearisation point (what Eq 26's M_Phi implies
   about the paper's linearisation point);
3. the pitch-row entries against hinge height at fixed wing kinematics (M_u's sign needs the
   hinge above the centre of mass).

Candidates (see the report for the conclusion):

(a) hinge height z_h = +0.1477, 0, -0.1477 body lengths (our z_b is dorsal);
(b) beta_c sign (ours: beta_c = -(beta - beta_trim), forward tilt positive), and the reference
    stroke plane (-47.5 deg as oidviz.aero's default, from the Dickinson lab's analysis code,
    unpublished; -55 deg as the Dickinson-lab flycity code's ``beta_strk``);
(c) phi_off sign, Phi as amplitude or peak-to-peak, and the data's stroke/deviation sign
    (fore-aft mirror of the measured wingbeat: phi -> -phi, alpha -> pi - alpha; deviation
    mirror: theta -> -theta);
(d) w positive up instead of down (Eq 26 printed in a w-up convention);
(e) the linearisation point: trim "full" (X = 0, Z = -mg, M = 0), "forces" (X = 0, Z = -mg,
    measured phi_off, pitch moment left), "none" (the measured reference kinematics, untrimmed,
    the paper's Sect 3.1 "reference condition"), body pitch and speed u0.

Sign transforms of (b)-(d) are applied to the linearised matrices (they are changes of
variable, x -> S x, u -> T u, i.e. A -> S A S, B -> S B T); model variants of (a), (c) and (e)
are rebuilt and re-trimmed.

Run:  /work/venv/bin/python benchmarks/qs_sign_study.py          (about 20 s)
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from oidviz import aero
from oidviz import wingbeat_reference as wb
from oidviz.aero.model import _Evaluator
from oidviz.plants import drosophila_hydei

NAMES = [*aero.EQ3_FREE_A, *aero.EQ3_FREE_B]
EQ26 = drosophila_hydei()


def free_entries(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The 13 free parameters of Eq 3 in the order of ``NAMES``."""
    return np.array(
        [A[aero.EQ3_FREE_A[n]] for n in aero.EQ3_FREE_A]
        + [B[aero.EQ3_FREE_B[n]] for n in aero.EQ3_FREE_B]
    )


REF = free_entries(EQ26.A, EQ26.B)


def mirrored_wingbeat(kind: str) -> dict:
    """Measured wingbeat with a sign convention flipped (``fore-aft`` or ``deviation``)."""
    out = {k: {"a0": v["a0"], "a": np.array(v["a"]), "b": np.array(v["b"])}
           for k, v in wb.COEFFICIENTS.items()}  # fmt: skip
    if kind == "fore-aft":  # phi -> -phi, alpha -> pi - alpha (leading edge still leads)
        for k in ("phi", "alpha"):
            out[k] = {"a0": -out[k]["a0"], "a": -out[k]["a"], "b": -out[k]["b"]}
        out["alpha"]["a0"] += np.pi
    elif kind == "deviation":  # theta -> -theta
        t = out["theta"]
        out["theta"] = {"a0": -t["a0"], "a": -t["a"], "b": -t["b"]}
    else:
        raise ValueError(f"kind: unknown mirror {kind!r}")
    return out


@dataclass(frozen=True)
class Case:
    label: str
    hinge_z: float = 0.1477
    u0: float = 0.368
    trim: str = "full"  # "full", "forces" or "none"
    body_pitch_deg: float = 47.5
    beta0_deg: float = -47.5
    wingbeat: str = "measured"  # "measured", "fore-aft", "deviation"
    beta_sign: float = 1.0  # -1: beta_c = +(beta - beta_trim)
    phioff_sign: float = 1.0  # -1: phi_off positive backward
    Phi_scale: float = 1.0  # 0.5: Phi read as peak-to-peak
    w_up: bool = False  # True: w positive up
    extra: dict = field(default_factory=dict)


def model_of(c: Case) -> aero.QSModel:
    return aero.QSModel(
        morphology=aero.Morphology(hinge=(0.2021, 0.1055, c.hinge_z)),
        body_pitch=float(np.deg2rad(c.body_pitch_deg)),
        beta0=float(np.deg2rad(c.beta0_deg)),
        wingbeat=None if c.wingbeat == "measured" else mirrored_wingbeat(c.wingbeat),
    )


def evaluate(c: Case):
    """Linearised A, B (with the case's sign transforms), the point, and the trim status."""
    model = model_of(c)
    if c.trim == "none":
        params, status = aero.reference_params(model), "-"
    else:
        tr = aero.trim(model, c.u0, mode=c.trim)
        params, status = tr.params, tr.status
    lin = aero.linearise(model, c.u0, params)
    S = np.diag([1.0, -1.0 if c.w_up else 1.0, 1.0, 1.0])
    # input u_new = T^-1 u_old with T = diag(Phi_scale^-1 ...): B_new = B_old T
    T = np.diag([1.0 / c.Phi_scale, c.beta_sign, c.phioff_sign])
    A = S @ lin.A @ S
    B = S @ lin.B @ T
    return free_entries(A, B), params, status, model


CASES = [
    Case("baseline: z_h=+0.1477, trim full"),
    # (a) hinge height
    Case("(a) z_h=0, full", hinge_z=0.0),
    Case("(a) z_h=-0.1477, full", hinge_z=-0.1477),
    Case("(a) z_h=+0.1477, forces", trim="forces"),
    Case("(a) z_h=0, forces", hinge_z=0.0, trim="forces"),
    Case("(a) z_h=-0.1477, forces", hinge_z=-0.1477, trim="forces"),
    Case("(a) z_h=+0.1477, none", trim="none"),
    Case("(a) z_h=-0.1477, none", hinge_z=-0.1477, trim="none"),
    # (b) stroke-plane sign / reference
    Case("(b) beta_c=+(b-b0), full", beta_sign=-1.0),
    Case("(b) beta_c=+(b-b0), forces", beta_sign=-1.0, trim="forces"),
    Case("(b) beta0=-55, none", beta0_deg=-55.0, trim="none"),
    # (c) stroke offset / amplitude / data sign
    Case("(c) phi_off>0 backward, full", phioff_sign=-1.0),
    Case("(c) phi_off>0 backward, forces", phioff_sign=-1.0, trim="forces"),
    Case("(c) Phi peak-to-peak, full", Phi_scale=0.5),
    Case("(c) fore-aft mirror data, full", wingbeat="fore-aft"),
    Case("(c) fore-aft mirror data, forces", wingbeat="fore-aft", trim="forces"),
    Case("(c) deviation mirror, full", wingbeat="deviation"),
    Case("(c) deviation mirror, forces", wingbeat="deviation", trim="forces"),
    # (d) w convention
    Case("(d) w positive up, full", w_up=True),
    Case("(d) w positive up, forces", w_up=True, trim="forces"),
    # (e) linearisation point
    Case("(e) pitch 40, full", body_pitch_deg=40.0),
    Case("(e) pitch 55, full", body_pitch_deg=55.0),
    Case("(e) u0=0.152, full", u0=0.152),
    Case("(e) u0=0.571, full", u0=0.571),
    Case("(e) u0=0 (hover), full", u0=0.0),
    Case("(e) u0=0 (hover), forces", u0=0.0, trim="forces"),
    Case("(e) u0=0.05, forces", u0=0.05, trim="forces"),
]

SHORT = ["X_u", "Z_u", "Z_w", "M_u", "M_w", "M_q", "X_Phi", "X_poff", "M_beta", "Z_Phi",
         "Z_poff", "M_Phi", "M_poff"]  # fmt: skip


def fmt(v: float, bad: bool) -> str:
    s = f"{v:.3g}"
    return f"{s + ('*' if bad else ''):>11s}"


def table(cases: list[Case]) -> None:
    head = f"{'configuration':36s}" + "".join(f"{n:>11s}" for n in SHORT) + "  agree  trim point"
    print(head)
    print(f"{'Eq 26 (paper)':36s}" + "".join(fmt(v, False) for v in REF))
    for c in cases:
        v, p, status, _ = evaluate(c)
        bad = np.sign(v) != np.sign(REF)
        point = (f"Phi {np.rad2deg(p.Phi):.1f} beta {np.rad2deg(p.beta):.1f} "
                 f"off {np.rad2deg(p.phi_off):.1f} [{status}]")  # fmt: skip
        print(f"{c.label:36s}" + "".join(fmt(x, b) for x, b in zip(v, bad, strict=True))
              + f"  {int((~bad).sum()):2d}/13  {point}")  # fmt: skip


def zu_study() -> None:
    """Z_u against u0 at the forces trim, split along the stroke-plane normal / in-plane."""
    print("\n[1] Z_u (1/s) against u0, trim 'forces' (X = 0, Z = -mg); Eq 26: +0.1188")
    print(f"{'u0 m/s':>7s} {'Z_u':>8s} {'tilt fwd':>9s} {'dZ/dn':>8s} {'dZ/dp':>8s}   "
          "(n: along the stroke-plane normal, up; p: in the plane, forward)")  # fmt: skip
    model = aero.QSModel()
    ev = _Evaluator(model)
    m, chi, h = model.morphology.mass, model.body_pitch, 1e-4
    for u0 in (0.0, 0.025, 0.05, 0.1, 0.2, 0.368, 0.571):
        tr = aero.trim(model, u0, mode="forces")
        wp = tr.params.as_array()
        b = wp[1]
        nb = np.array([-np.sin(b), np.cos(b)])  # normal, body (x fwd, z dorsal)
        n_fu = np.array([nb[0] * np.cos(chi) - nb[1] * np.sin(chi),
                         nb[0] * np.sin(chi) + nb[1] * np.cos(chi)])  # (fwd, up)  # fmt: skip
        n_d = np.array([n_fu[0], -n_fu[1]])  # (u, w) components, w down
        p_d = np.array([n_fu[1], n_fu[0]])

        def dZ(d, u0=u0, wp=wp):
            zp = ev.forces(u0 + h * d[0], h * d[1], 0.0, wp)[1]
            zm = ev.forces(u0 - h * d[0], -h * d[1], 0.0, wp)[1]
            return (zp - zm) / (2 * h) / m

        tilt = np.rad2deg(np.arctan2(n_fu[0], n_fu[1]))
        print(f"{u0:7.3f} {dZ((1.0, 0.0)):+8.3f} {tilt:9.1f} {dZ(n_d):+8.3f} {dZ(p_d):+8.3f}")


def mphi_study() -> None:
    """M_Phi against the pitch moment at the linearisation point."""
    print("\n[2] M_Phi and X_phioff against the pitch moment M0 left at the linearisation point")
    print("    (M0 in mg L_body; d_off = phi_off - phi_off(moment trim), deg)")
    r = REF
    i_mp, i_mo, i_xo = NAMES.index("M_Phi"), NAMES.index("M_phioff"), NAMES.index("X_phioff")
    Phi_ref = aero.reference_params(aero.QSModel()).Phi
    implied = np.rad2deg(r[i_mp] * Phi_ref / (2 * r[i_mo]))
    ratio = r[i_mp] / r[i_mo]
    print(
        f"    Eq 26: M_Phi/M_phioff = {ratio:+.3f} rad; if M ~ Phi^2 (M_Phi = 2 M0/Phi) the paper's"
    )
    print(
        f"    point is d_off = M_Phi Phi / (2 M_phioff) = {implied:+.1f} deg (Phi = measured 64.0)"
    )
    model = aero.QSModel()
    tr_full = aero.trim(model, 0.368, mode="full")
    off_trim = tr_full.params.phi_off
    mgL = model.morphology.weight * model.morphology.body_length
    print(f"{'phi_off deg':>12s} {'d_off':>7s} {'M0/mgL':>8s} {'M_Phi':>9s} {'M_poff':>9s} "
          f"{'ratio':>7s} {'2M0/(Phi Iyy)':>14s} {'X_poff':>8s}")  # fmt: skip
    x_ref = aero.reference_params(model)
    for off_deg in (-10.0, -5.0, 0.0, np.rad2deg(off_trim), 5.0, 10.0, 14.7, 20.0):
        # the measured wingbeat moved to this offset; trim "forces" re-solves Phi and beta so
        # that only the pitch moment is left unbalanced
        m2 = aero.QSModel(wingbeat={k: {"a0": (v["a0"] + np.deg2rad(off_deg) - x_ref.phi_off)
                                        if k == "phi" else v["a0"], "a": v["a"], "b": v["b"]}
                                    for k, v in wb.COEFFICIENTS.items()})  # fmt: skip
        tr = aero.trim(m2, 0.368, mode="forces")
        wp = tr.params
        s = aero.stroke_averaged(m2, 0.368, params=wp)
        lin = aero.linearise(m2, 0.368, wp)
        v = free_entries(lin.A, lin.B)
        pred = 2 * s.M / (wp.Phi * model.morphology.I_yy)
        print(f"{off_deg:12.2f} {np.rad2deg(wp.phi_off - off_trim):+7.1f} {s.M / mgL:+8.3f} "
              f"{v[i_mp]:+9.0f} {v[i_mo]:+9.0f} {v[i_mp] / v[i_mo]:+7.3f} {pred:+14.0f} "
              f"{v[i_xo]:+8.3f}")  # fmt: skip


def hinge_study() -> None:
    """Pitch-row entries against hinge height at fixed wing kinematics (trim 'forces')."""
    print(
        "\n[3] pitch-row entries against hinge height z_h (body lengths, + dorsal) at fixed "
        "kinematics (trim 'forces': measured phi_off, so only the moment arm changes)"
    )
    print("    Eq 26: M_u = +6281 (the extra backward force of a speed increase, X_u < 0, acts "
          "above the centre of mass -> nose-up), M_w = +7161, M_beta = -14399")  # fmt: skip
    for z in (0.1477, 0.05, 0.0, -0.05, -0.1477):
        v, p, _, _ = evaluate(Case("", hinge_z=z, trim="forces"))
        row = "  ".join(f"{n} {v[NAMES.index(n)]:+8.0f}" for n in ("M_u", "M_w", "M_q", "M_beta"))
        print(f"    z_h {z:+.4f}: {row}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table-only", action="store_true", help="skip the three studies")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    print("command: " + " ".join([sys.executable, *sys.argv]))
    print("free Eq 3 entries (q' rows in 1/s^2 per unit; '*' = sign differs from Eq 26)\n")
    table(CASES)
    if not args.table_only:
        zu_study()
        mphi_study()
        hinge_study()
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
