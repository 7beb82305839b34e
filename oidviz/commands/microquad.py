"""``oidviz microquad``: reproduce the micro-quadrotor case (paper Sect 5.1.1–5.4.1)."""

from __future__ import annotations

import argparse
import json

import numpy as np

from oidviz.identify import DERIVATIVES, METHODS
from oidviz.inverse import OBJECTIVES
from oidviz.microquad import PAPER, run_microquad


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``microquad`` subcommand and its options to the ``oidviz`` command line.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``oidviz`` parser's subcommand action (``add_subparsers()``); the new parser's
        ``func`` is :func:`run`.
    """
    p = sub.add_parser(
        "microquad",
        help="simulate the Eq 21 loop, run OID, compare K̂ and Q̂/R̂ with the design",
        description="Simulate the micro-quadrotor position loop (Eq 21, Fig 7 square wave, "
        "100 Hz, 40 s), add white measurement noise, identify A_cl from the sampled states "
        "and reference alone, extract K̂ (Eq 7), invert LQR (Eq 9–12), and print the result "
        "beside the paper's figures.",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help="measurement noise σ as a fraction of each state's std (0.01 = 1%%)",
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument("--method", choices=METHODS, default="output_error")
    p.add_argument("--derivative", choices=DERIVATIVES[:2], default="savgol")
    p.add_argument("--objective", choices=OBJECTIVES, default="max_diagonal")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _row(label, values, fmt="{:>10.4f}"):
    return f"{label:<28}" + "".join(fmt.format(v) for v in values)


def run(args: argparse.Namespace) -> int:
    """Run the micro-quadrotor case and print it beside the paper's figures.

    Prints K (our Riccati solve and Eq 20), K̂ and its deviation, the identified q row of
    A_cl, the inverse-LQR verdict, Q̂/R̂ against the design and Eq 30, and the chirp
    validation fit; with ``--json``, :meth:`oidviz.microquad.MicroquadCase.to_dict` as one
    JSON object instead.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz microquad`` options: ``noise`` (measurement noise SD as a
        fraction of each state's SD, >= 0), ``seed`` (noise seed), ``method`` (one of
        :data:`oidviz.identify.METHODS`), ``derivative`` (``savgol`` or ``central``: how
        the state derivatives are estimated), ``objective`` (one of
        :data:`oidviz.inverse.OBJECTIVES`) and ``json`` (bool).

    Returns
    -------
    int
        The process exit code: 0 (the case reports a failed inverse in its output).

    Raises
    ------
    ValueError
        ``--noise`` negative, not finite or above 1 (:func:`oidviz.cli.main` prints it and exits 2).
    """
    case = run_microquad(
        noise=args.noise,
        seed=args.seed,
        method=args.method,
        derivative=args.derivative,
        objective=args.objective,
    )
    d = case.to_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    names = ("x_i", "x", "u", "q", "theta")
    print(
        f"micro-quadrotor OID  noise={args.noise:g} (fraction of state std)  seed={args.seed}  "
        f"method={d['method']} derivative={d['derivative']}"
    )
    print(_row("", names, "{:>10}"))
    print(_row("K, our Riccati solve", d["K_true"]))
    print(_row("K, paper Eq 20", PAPER["K_eq20"]))
    print(_row("K̂ (identified)", d["K_hat"]))
    print(_row("K̂ deviation %", d["K_deviation_pct"], "{:>10.4f}"))
    print(_row("K̂ paper Eq 28", PAPER["K_hat_eq28"]))
    print(
        f"  paper: deviations {PAPER['K_deviation_pct_range'][0]}–"
        f"{PAPER['K_deviation_pct_range'][1]}%; "
        f"ours: max {d['K_max_deviation_pct']:.4g}%"
    )
    print("identified A_cl (q row):")
    print(_row("  ours", np.asarray(d["A_cl_hat"])[3], "{:>10.3f}"))
    print(_row("  paper Sect 5.2.1", PAPER["A_cl_q_row_identified"], "{:>10.3f}"))
    print(
        f"inverse LQR: {d['inverse_status']}"
        + (f" — {d['inverse_reason']}" if d["inverse_reason"] else "")
    )
    print(_row("Q/R design (Eq 19)", d["QR_design"]))
    if d["QR_hat"] is not None:
        print(_row("Q̂/R̂ (ours)", d["QR_hat"]))
        print(_row("Q̂/R̂ paper Eq 30", PAPER["QR_hat_eq30"]))
        print(_row("Q̂/R̂ error %", d["QR_error_pct"], "{:>10.4f}"))
        print(
            f"  mean Q̂/R̂ error: ours {d['QR_mean_error_pct']:.4g}%, paper "
            f"{PAPER['QR_mean_error_pct']}%; max |off-diagonal|/max diagonal "
            f"{d['Q_hat_max_offdiag_ratio']:.2g}"
        )
    print(_row("validation fit % (chirp)", d["validation_fit_pct"], "{:>10.2f}"))
    return 0
