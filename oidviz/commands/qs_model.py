"""``oidviz qs-model``: the open-loop D. hydei model from the quasi-steady wing model (Eq 23-26)."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from oidviz.plants import drosophila_hydei


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``qs-model`` subcommand and its options to the ``oidviz`` command line.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``oidviz`` parser's subcommand action (``add_subparsers()``); the new parser's
        ``func`` is :func:`run`.
    """
    p = sub.add_parser(
        "qs-model",
        help="build A, B from the quasi-steady wing model and compare with Eq 26",
        description="Trim the blade-element quasi-steady model (Dickinson et al. 1999 "
        "coefficients, measured mean wingbeat, D. hydei morphology) in level flight at u0, "
        "linearise it by central differences and print A, B beside the paper's Eq 26, the "
        "eigenvalues of both and the mean vertical force over body weight at the reference "
        "kinematics.",
    )
    p.add_argument("--u0", type=float, default=0.368, help="forward speed, m/s (default 0.368)")
    p.add_argument(
        "--trim-mode",
        choices=("full", "forces"),
        default="full",
        help="full: solve Phi, beta, phi_off for X=0, Z=-mg, M=0; forces: solve "
        "Phi, beta for X=0, Z=-mg and hold the measured phi_off",
    )
    p.add_argument(
        "--mass-mg",
        type=float,
        default=None,
        help="body mass, mg (default 2.05, midpoint of 1.8-2.3)",
    )
    p.add_argument("--rotational", action="store_true", help="include the rotational force")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _pairs(ev) -> list[list[float]]:
    return [[float(e.real), float(e.imag)] for e in ev]


def run(args: argparse.Namespace) -> int:
    """Build the quasi-steady A, B at ``--u0`` and print them beside Eq 26.

    Prints the trim, the weight support at the reference kinematics, the step study, the
    first three rows of A and B against Eq 26 with their signs, and both sets of
    eigenvalues; with ``--json``, all of it as one JSON object.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz qs-model`` options: ``u0`` (forward speed, m/s, finite and
        >= 0), ``trim_mode`` (``"full"``: solve Φ, β, φ_off; ``"forces"``: solve Φ, β and
        hold the measured φ_off), ``mass_mg`` (body mass, mg, > 0; None for the default
        morphology), ``rotational`` (bool: include the rotational force) and ``json``
        (bool).

    Returns
    -------
    int
        The process exit code: 0 when the model was built (status ``"ok"``), else 1 (the
        output gives the status and reason).

    Raises
    ------
    ValueError
        Naming the option: ``--u0`` negative or not finite, or ``--mass-mg`` not positive
        (:func:`oidviz.cli.main` prints it and exits 2).
    """
    from oidviz import aero

    if not math.isfinite(args.u0) or args.u0 < 0:
        raise ValueError(f"--u0: must be a finite speed >= 0 m/s, got {args.u0}")
    kw = {"rotational": bool(args.rotational)}
    if args.mass_mg is not None:
        if not math.isfinite(args.mass_mg) or args.mass_mg <= 0:
            raise ValueError(f"--mass-mg: must be positive, got {args.mass_mg}")
        kw["morphology"] = aero.Morphology(mass=args.mass_mg * 1e-6)
    model = aero.QSModel(**kw)
    res = aero.build_qs_plant(model, args.u0, trim_mode=args.trim_mode)
    eq26 = drosophila_hydei()
    ev26 = np.linalg.eigvals(eq26.A)
    signs = {}
    for name, (i, j) in aero.EQ3_FREE_A.items():
        signs[name] = bool(np.sign(res.A[i, j]) == np.sign(eq26.A[i, j]))
    for name, (i, j) in aero.EQ3_FREE_B.items():
        signs[name] = bool(np.sign(res.B[i, j]) == np.sign(eq26.B[i, j]))
    out = {
        "status": res.status,
        "reason": res.reason,
        "u0": res.u0,
        "A": res.A.tolist(),
        "B": res.B.tolist(),
        "eigenvalues": _pairs(res.eigenvalues),
        "weight_support_ratio": res.weight_support_ratio,
        "eq26": {"A": eq26.A.tolist(), "B": eq26.B.tolist(), "eigenvalues": _pairs(ev26)},
        "eq3_free_sign_match": signs,
        "step_study_max_rel_change": res.linearisation.max_rel_change,
        "build_seconds": res.build_seconds,
        "parameters": res.parameters,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0 if res.status == "ok" else 1
    tr = res.trim
    status = res.status + (f": {res.reason}" if res.reason else "")
    print(
        f"quasi-steady D. hydei model at u0 = {res.u0:g} m/s  "
        f"(status {status}, built in {res.build_seconds:.3f} s)"
    )
    print(
        f"trim ({args.trim_mode}): Phi = {np.rad2deg(tr.params.Phi):.2f} deg, "
        f"beta = {np.rad2deg(tr.params.beta):.2f} deg (body-relative, nose-up +), "
        f"phi_off = {np.rad2deg(tr.params.phi_off):.2f} deg; solved {', '.join(tr.solved)}; "
        f"residual X/mg, (Z+mg)/mg, M/(mg L) = {np.array2string(tr.residual, precision=2)}"
    )
    print(
        f"mean vertical force / weight at the reference kinematics: "
        f"{res.weight_support_ratio:.3f}  (mass {model.morphology.mass * 1e6:.3g} mg)"
    )
    print(
        f"step study: max relative change of any entry over a decade of steps "
        f"{res.linearisation.max_rel_change:.2e}"
    )
    cols = ("", "ours", "Eq 26", "sign")
    print(f"{cols[0]:<14}{cols[1]:>14}{cols[2]:>14}{cols[3]:>7}")
    for mat, ref, rows, colnames, label in (
        (res.A, eq26.A, aero.STATE_NAMES, aero.STATE_NAMES, "A"),
        (res.B, eq26.B, aero.STATE_NAMES, aero.INPUT_NAMES, "B"),
    ):
        for i, r in enumerate(rows[:3]):
            for j, c in enumerate(colnames):
                same = "ok" if np.sign(mat[i, j]) == np.sign(ref[i, j]) else "DIFF"
                entry = f"{label}[{r}'/{c}]"
                print(f"{entry:<14}{mat[i, j]:>14.4g}{ref[i, j]:>14.4g}{same:>7}")
    print(
        "free entries of Eq 3 with the sign of Eq 26: "
        f"{sum(signs.values())}/{len(signs)}"
        + (
            ""
            if all(signs.values())
            else f" (differ: {', '.join(k for k, v in signs.items() if not v)})"
        )
    )

    def fmt(ev):
        ev = sorted(ev, key=lambda z: (z.real, z.imag))
        return ", ".join(f"{e.real:.3f}{e.imag:+.3f}j" for e in ev)

    print(f"eigenvalues ours : {fmt(res.eigenvalues)}")
    print(f"eigenvalues Eq 26: {fmt(ev26)}")
    return 0 if res.status == "ok" else 1
