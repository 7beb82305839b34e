"""Simulators that write datasets with known ground truth.

:mod:`oidviz.synth.dhydei` -- synthetic *Drosophila hydei* trials (Eq 26 plant under a known
LQR controller, wing kinematics, tracking noise), built from :mod:`oidviz.synth.loop` (the true
controller and closed loop), :mod:`oidviz.synth.flight` (trim, lateral motion, manoeuvres) and
:mod:`oidviz.synth.wings` (pose, wing motion, tracking errors, in-stroke loads);
:mod:`oidviz.synth.criteria` -- the paper's straight-flight criteria on true series;
:mod:`oidviz.synth.noise` -- random signals;
:mod:`oidviz.synth.validation` -- measured against true wing inputs (the cross-talk regression).
"""

from oidviz.synth.criteria import segment_is_straight, straight_windows
from oidviz.synth.dhydei import (
    Q_TRUE,
    R_TRUE,
    SynthConfig,
    SynthError,
    generate_dataset,
    generate_trial,
    straight_plan,
    true_controller,
)

__all__ = [
    "Q_TRUE",
    "R_TRUE",
    "SynthConfig",
    "SynthError",
    "generate_dataset",
    "generate_trial",
    "straight_plan",
    "true_controller",
    "segment_is_straight",
    "straight_windows",
]
