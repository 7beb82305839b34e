"""Accepted straight-flight segments against the generator's, and the pipeline's statuses.

Run:  python benchmarks/segments_vs_truth.py DATASET.h5
(e.g. after ``oidviz generate --trials 92 --seed 2018 --out /tmp/dh92.h5``). Analyses every
trial with the default settings (``oidviz.insect.analyze_trial``, no bootstrap) from the
tracked poses alone; the ground truth only scores: a built segment is found when an
accepted one overlaps it; overlap = shared time / built segment length; extra = accepted
segments overlapping no built one.
"""

from __future__ import annotations

import collections
import statistics
import sys
import time

from oidviz.insect import AnalysisSettings, analyze_trial
from oidviz.io import DatasetFile


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print(__doc__)
        return 2
    print(f"command: python benchmarks/segments_vs_truth.py {argv[0]}")
    t0 = time.perf_counter()
    ds = DatasetFile(argv[0])
    found = missed = extra = without = 0
    overlaps, statuses, errors = [], collections.Counter(), []
    for s in ds.summary():
        trial = ds.load(s["trial_id"])
        res = analyze_trial(trial, AnalysisSettings())
        statuses[res.status] += 1
        if res.K_error is not None:
            errors.append(res.K_error)
        seg = res.segmentation
        acc = [] if seg is None else [(c.t_start, c.t_stop) for c in seg.accepted]
        built = trial.ground_truth.straight_segments
        if built.shape[0]:
            a, b = built[0]
            ov = [max(0.0, min(b, d) - max(a, c)) / (b - a) for c, d in acc]
            best = max(ov, default=0.0)
            overlaps.append(best)
            found += best > 0
            missed += best == 0
            extra += sum(o == 0 for o in ov)
        else:
            extra += len(acc)
            without += not acc
    print(
        f"built segments {found + missed}: found {found}, missed {missed}; extra accepted "
        f"segments {extra}; trials correctly without any {without}"
    )
    if overlaps:
        print(
            f"overlap of the built segment: median {statistics.median(overlaps):.2f}, "
            f"worst {min(overlaps):.2f}"
        )
    print(f"statuses {dict(statuses)}")
    if errors:
        print(
            f"K_error of the reported K̂ over {len(errors)} analysed trials: median "
            f"{statistics.median(errors):.3f} ({min(errors):.3f}–{max(errors):.3f})"
        )
    print(f"{len(ds.summary())} trials; {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
