"""Model-based smoother vs Savitzky–Golay states on synthetic straight segments.

For each tracking-noise scale, ``--trials`` synthetic trials with one 57–70-wingbeat straight
segment (``SynthConfig(straight_fraction=1.0, tracking_noise_scale=S,
straight_wingbeats=(57, 70))``, ``generate_trial(seed, i, cfg, straight=True)``) are
prepared and analysed on the direct route (``AnalysisSettings(route="direct",
noise_budget=False)``), which gives the segment, its matched-filtered de-meaned
Savitzky–Golay states ``x_seg`` and inputs ``u_seg``. On the same frames
:func:`oidviz.kinematics.smoother.smooth_body_states` (Eq 26 plant, measured inputs, raw
pose; noise intensities and tracking-noise scale fitted by ML) gives the smoothed states.

Printed per scale and estimator:

* RMS error of ``u, w`` (mm/s), ``q`` (rad/s), ``θ`` (deg), each de-meaned over the
  segment, against the true states ``ground_truth.x_true`` (unfiltered);
* ``‖K̂ − K_true‖_F / ‖K_true‖_F`` of ``extract.direct_gain(x̂, u_seg)``, median and worst,
  and its exact decomposition (the regression is linear in the regressand; ``u_seg`` = the
  matched-filtered true input + input-measurement error ``e``, and the true input is
  ``−K_true x_f + n_f`` with ``x_f``, ``n_f`` the matched-filtered true states and motor
  noise, plus feed-forward, zero on these segments): medians of
  ``‖K̂(−K_true x_f) − K_true‖`` (errors in variables: attenuation), ``‖K̂(n_f)‖`` (motor
  noise the state estimate correlates with; nonzero for the true states too, as the
  band-limited motor noise drives them) and ``‖K̂(e)‖`` (input-measurement error the state
  estimate correlates with: the smoother's states are computed FROM the measured inputs,
  so this is where a bias from that would show), each relative to ``‖K_true‖``. The n and
  e terms hold sampling noise as well as bias (for the true states they are not zero), so
  they bound the bias from above;
* ``Kcl``: the same error of the closed-loop route (identify ``A_cl`` by equation error
  with Savitzky–Golay derivatives of the state estimate, then Eq 7; the settings of
  :mod:`oidviz.insect.stages`), median and worst;
* the smoother's wall time per segment (s);
* the smoother's RMS posterior SD, and its calibration: median of RMS error / RMS SD per
  state (1 = its error bands are right; the SD is of the absolute state, so it also holds
  the trim's uncertainty that de-meaning removes, and a ratio a little under 1 is expected).

Estimators: ``SG`` (``res.x_seg``), ``KS`` (smoother, measured inputs), ``KS+MF`` (the
smoother's states through a one-wingbeat moving average, the matched filter the inputs
had), ``KS-noinput`` (smoother with the inputs replaced by zeros: states from the pose and
the plant's free response alone), and ``truth`` (the true states: the regression's floor
with these inputs).

Usage: ``nice python benchmarks/bench_smoother.py --trials 8 --seed 0``
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from oidviz.extract import direct_gain, extract_gain
from oidviz.filters import apply_filter, moving_average
from oidviz.identify import identify
from oidviz.insect import AnalysisSettings, analyze, prepare_trial
from oidviz.insect.stages import _closed_loop_structure, _odd  # the route's own settings
from oidviz.kinematics.smoother import smooth_body_states
from oidviz.plants import drosophila_hydei
from oidviz.synth import SynthConfig, generate_trial

UNITS = np.array([1e3, 1e3, 1.0, np.degrees(1.0)])  # m/s -> mm/s, rad/s, rad -> deg


def _k_err(K: np.ndarray, K_true: np.ndarray) -> float:
    return float(np.linalg.norm(K - K_true) / np.linalg.norm(K_true))


def _k_closed_loop(ts, xs, fs, fwb, plant) -> np.ndarray | None:
    """The closed-loop route as :mod:`oidviz.insect.stages` runs it (A_cl, then Eq 7)."""
    try:
        ident = identify(
            ts, xs, np.ones((ts.size, 1)), structure=_closed_loop_structure(),
            method="equation_error", derivative="savgol", savgol_window=_odd(fs / fwb / 2),
        )  # fmt: skip
        return extract_gain(plant.A, plant.B, ident.A_cl).K
    except ValueError:
        return None


def run(scales: list[float], n_trials: int, seed: int, spw: int) -> None:
    plant = drosophila_hydei()
    settings = AnalysisSettings(route="direct", noise_budget=False)
    for S in scales:
        cfg = SynthConfig(
            straight_fraction=1.0, tracking_noise_scale=S, straight_wingbeats=(57, 70)
        )
        rows: dict[str, dict[str, list]] = {}
        true_sd = []
        post_sd = []
        skipped = []
        for i in range(n_trials):
            trial = generate_trial(seed, i, cfg, straight=True)
            prep = prepare_trial(trial)
            res = analyze(prep, settings, inverse=False)
            if res.x_seg is None:
                skipped.append((i, res.status))
                continue
            gt = trial.ground_truth
            fs = float(trial.frame_rate)
            i0 = int(np.searchsorted(trial.t, res.t_seg[0]))
            i1 = i0 + res.t_seg.size
            assert np.allclose(trial.t[i0:i1], res.t_seg)
            xt = gt.x_true[i0:i1] - gt.x_true[i0:i1].mean(0)
            spec = settings.filter_spec(fs, prep.f_wingbeat)

            def filt(z, spec=spec, i0=i0, i1=i1):
                zf = apply_filter(spec, z).y[i0:i1]
                return zf - np.nanmean(zf, 0)

            ut, n_f, x_f = filt(gt.u_true), filt(gt.series["u_motor_noise"]), filt(gt.x_true)
            e_f = res.u_seg - ut
            fb = -x_f @ gt.K_true.T
            true_sd.append(np.std(xt, 0))
            common = (fs, trial.position, trial.q_body, trial.valid, prep.body.velocity, prep.u,
                      prep.f_wingbeat, plant.A, plant.B, i0, i1)  # fmt: skip
            est = {"SG": (res.x_seg, float("nan"))}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tic = time.perf_counter()
                sm = smooth_body_states(*common, samples_per_wingbeat=spw)
                t_ks = time.perf_counter() - tic
                tic = time.perf_counter()
                sm0 = smooth_body_states(*common, samples_per_wingbeat=spw, use_inputs=False)
                t_ks0 = time.perf_counter() - tic
            xk = sm.x - sm.x.mean(0)
            post_sd.append(np.sqrt(np.mean(sm.sd**2, axis=0)))
            est["KS"] = (xk, t_ks)
            xmf = moving_average(sm.x, fs, 1.0 / prep.f_wingbeat, edges="shrink")
            est["KS+MF"] = (xmf - xmf.mean(0), t_ks)
            est["KS-noinput"] = (sm0.x - sm0.x.mean(0), t_ks0)
            est["truth"] = (xt, float("nan"))
            ok = np.all(np.isfinite(np.column_stack([ut, n_f, x_f])), axis=1)
            nK = np.linalg.norm(gt.K_true)
            for name, (xh, tt) in est.items():
                r = rows.setdefault(name, {k: [] for k in ("rms", "K", "eiv", "n", "e", "t", "cl")})
                Kc = _k_closed_loop(res.t_seg - res.t_seg[0], xh, fs, prep.f_wingbeat, plant)
                r["cl"].append(np.nan if Kc is None else _k_err(Kc, gt.K_true))
                r["rms"].append(np.sqrt(np.mean((xh - xt) ** 2, axis=0)))
                r["K"].append(_k_err(direct_gain(xh, res.u_seg), gt.K_true))
                r["eiv"].append(_k_err(direct_gain(xh[ok], fb[ok]), gt.K_true))
                r["n"].append(np.linalg.norm(direct_gain(xh[ok], n_f[ok])) / nK)
                r["e"].append(np.linalg.norm(direct_gain(xh[ok], e_f[ok])) / nK)
                r["t"].append(tt)
            if res.K_error_closed_loop is not None:  # the route's own result, reproduced
                assert abs(rows["SG"]["cl"][-1] - res.K_error_closed_loop) < 1e-9
            print(
                f"  scale {S:g} seed {seed} trial {i}: {i1 - i0} frames, "
                f"K err SG {rows['SG']['K'][-1]:.3f} KS {rows['KS']['K'][-1]:.3f}, "
                f"fitted tracking scale {sm.tracking_noise['scale']:.3g}, "
                f"noise {np.array2string(sm.process_noise, precision=3)}, "
                f"{sm.n_likelihood_evals} batched passes, {t_ks:.2f} s",
                flush=True,
            )
        n = len(true_sd)
        print(f"\ntracking noise x{S:g}: {n} segments (seed {seed}, trials 0..{n_trials - 1}"
              f"{'; skipped ' + str(skipped) if skipped else ''})")  # fmt: skip
        sd = np.median(np.array(true_sd), 0) * UNITS
        hdr = (f"{'estimator':<11} {'u mm/s':>8} {'w mm/s':>8} {'q rad/s':>8} {'θ deg':>7}"
               f"  {'K med':>6} {'K worst':>7}  {'EIV':>6} {'n':>6} {'e':>6}"
               f"  {'Kcl med':>7} {'worst':>6}  {'s/seg':>6}")  # fmt: skip
        print(hdr)
        print(f"{'true SD':<11} {sd[0]:8.3f} {sd[1]:8.3f} {sd[2]:8.3f} {sd[3]:7.3f}")
        for name, r in rows.items():
            e = np.median(np.array(r["rms"]), 0) * UNITS
            K = np.array(r["K"])
            dec = [np.median(r[k]) for k in ("eiv", "n", "e")]
            tt = np.nanmedian(r["t"]) if np.any(np.isfinite(r["t"])) else float("nan")
            ts = f"{tt:6.2f}" if np.isfinite(tt) else f"{'-':>6}"
            print(f"{name:<11} {e[0]:8.3f} {e[1]:8.3f} {e[2]:8.3f} {e[3]:7.3f}"
                  f"  {np.median(K):6.3f} {K.max():7.3f}  {dec[0]:6.3f} {dec[1]:6.3f}"
                  f" {dec[2]:6.3f}  {np.nanmedian(r['cl']):7.3f} {np.nanmax(r['cl']):6.3f}"
                  f"  {ts}")  # fmt: skip
        ps = np.median(np.array(post_sd), 0) * UNITS
        ratio = np.median(np.array(rows["KS"]["rms"]) / np.array(post_sd), 0)
        print(f"{'KS post. SD':<11} {ps[0]:8.3f} {ps[1]:8.3f} {ps[2]:8.3f} {ps[3]:7.3f}"
              f"   (median RMS posterior SD; error/SD {np.round(ratio, 2).tolist()})")  # fmt: skip
        print("(RMS errors: medians over segments; K: ‖K̂ − K_true‖_F/‖K_true‖_F; EIV, n, e:"
              " medians of the terms of K̂ − K_true, relative)\n", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scales", default="0,0.5,1", help="tracking-noise scales, comma-separated")
    ap.add_argument("--samples-per-wingbeat", type=int, default=1)
    a = ap.parse_args()
    scales = [float(s) for s in a.scales.split(",")]
    print(f"bench_smoother: seed {a.seed}, {a.trials} trials per scale, scales {scales}, "
          f"{a.samples_per_wingbeat} sample(s) per wingbeat")  # fmt: skip
    run(scales, a.trials, a.seed, a.samples_per_wingbeat)


if __name__ == "__main__":
    main()
