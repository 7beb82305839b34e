"""How the tracked (noisy) synthetic data compare with their ground truth, stage by stage.

Run:  /work/venv/bin/python benchmarks/synth_vs_measured.py [DATASET.h5]
(default: the shipped dataset). Uses other modules' public APIs:
``oidviz.kinematics.body_kinematics`` / ``wing_kinematics`` and ``oidviz.segments``.

Prints, for body-kinematics Savitzky-Golay windows of 10, 20 and 40 ms, the RMS error of the
measured heading rate before the escape and how many of the built straight segments
``oidviz.segments.straight_segments`` finds from the tracked data (overlap, IoU of the best
match, extra segments); then the error of the measured wing inputs (perturbations from the
trial mean) against the truth averaged over one wingbeat, at tracking-noise scale 0 and 1.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.ndimage import uniform_filter1d

from oidviz.io import default_dataset_path, load_dataset
from oidviz.kinematics import body_kinematics, wing_kinematics
from oidviz.segments import SegmentCriteria, straight_segments
from oidviz.synth import SynthConfig, generate_trial
from oidviz.synth.criteria import first_escape_index


def segments_report(trials) -> None:
    for win in (0.01, 0.02, 0.04):
        crit = SegmentCriteria(min_wingbeats=20, reference="segment")
        found = missed = extra = 0
        ious, r_err = [], []
        for tr in trials:
            gt = tr.ground_truth
            f = gt.params["wingbeat_hz"]
            bk = body_kinematics(tr.position, tr.q_body, tr.frame_rate, tr.valid, window_s=win)
            ie = first_escape_index(gt.series["r"])
            r_err.append(np.nanstd(bk.r[:ie] - gt.series["r"][:ie]))
            seg = straight_segments(
                bk.t, bk.u, bk.theta, bk.r, f, defined=bk.defined, criteria=crit
            )
            acc = [(c.t_start, c.t_stop) for c in seg.accepted]
            if gt.straight_segments.shape[0]:
                a, b = gt.straight_segments[0]
                ov = [max(0.0, min(b, d) - max(a, c)) / (max(b, d) - min(a, c)) for c, d in acc]
                best = max(ov, default=0.0)
                ious.append(round(best, 2))
                found += best > 0
                missed += best == 0
                extra += sum(1 for o in ov if o == 0)
            else:
                extra += len(acc)
        n = found + missed
        print(
            f"window {win * 1e3:.0f} ms: heading-rate error RMS "
            f"{np.degrees(np.mean(r_err)):.0f} deg/s;"
            f" built segments {n}: found {found}, missed {missed}, extra {extra}; IoU {ious}"
        )


def inputs_report(seed=2018, n=4) -> None:
    for scale in (0.0, 1.0):
        errs, sds, cors = [], [], []
        for i in range(n):
            tr = generate_trial(seed, i, SynthConfig(tracking_noise_scale=scale), straight=False)
            gt = tr.ground_truth
            wk = wing_kinematics(tr.frame_rate, tr.q_body, tr.q_left, tr.q_right, tr.valid)
            m = wk.defined.copy()
            m[first_escape_index(gt.series["r"]) :] = False
            W = int(round(tr.frame_rate / gt.params["wingbeat_hz"]))
            truth = uniform_filter1d(gt.u_ref + gt.u_true, W, axis=0)[m]
            # model beta_c (Eq 26 sense, forward tilt +) = -kinematic beta_c (nose-up +), as
            # oidviz.insect.model_inputs maps it
            meas = np.column_stack([wk.Phi, -wk.beta_c, wk.phi_off])[m]
            meas, truth = meas - meas.mean(0), truth - truth.mean(0)
            errs.append(np.sqrt(np.mean((meas - truth) ** 2, axis=0)))
            sds.append(truth.std(0))
            cors.append([np.corrcoef(meas[:, k], truth[:, k])[0, 1] for k in range(3)])
        print(
            f"tracking noise scale {scale}: [Phi, beta_c, phi_off] perturbation error RMS "
            f"{np.degrees(np.mean(errs, 0)).round(2)} deg vs true RMS "
            f"{np.degrees(np.mean(sds, 0)).round(2)} deg; correlation {np.mean(cors, 0).round(2)}"
        )


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path = argv[0] if argv else default_dataset_path()
    print(f"command: python benchmarks/synth_vs_measured.py {' '.join(argv)}  (dataset {path})")
    segments_report(load_dataset(path))
    inputs_report()
    return 0


if __name__ == "__main__":
    sys.exit(main())
