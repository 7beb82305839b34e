"""High-speed video in: camera models and calibration files, synthetic rendering, a tracker.

The measurement stage in front of :mod:`oidviz.trials`: :mod:`oidviz.video.camera` (OpenCV
camera model, DLT and OpenCV YAML calibrations, triangulation), :mod:`oidviz.video.render`
(a trial's true poses drawn as backlit high-speed video) and :mod:`oidviz.video.track`
(silhouettes back to a :class:`~oidviz.trials.Trial`). No UI imports.
"""
