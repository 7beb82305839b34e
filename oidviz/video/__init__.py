"""High-speed video in: camera models and calibration files, synthetic rendering, a tracker.

The measurement stage in front of :mod:`oidviz.trials`: :mod:`oidviz.video.camera` (OpenCV
camera model, default rig), :mod:`oidviz.video.calibration` (DLT and OpenCV YAML calibration
files), :mod:`oidviz.video.triangulation` (points from several views),
:mod:`oidviz.video.render` (a trial's true poses drawn as backlit high-speed video, frame by
frame by :mod:`oidviz.video.draw`: fly model, silhouettes, image formation) and
:mod:`oidviz.video.track` (silhouettes back to a :class:`~oidviz.trials.Trial`), which runs
:mod:`oidviz.video.recording` (the recording folder), :mod:`oidviz.video.silhouette`
(silhouettes, body position and axis), :mod:`oidviz.video.wing_fit` (roll and wing angles)
and :mod:`oidviz.video.score` (errors against true poses); :mod:`oidviz.video.overlay` reads
a trial's frames lazily and projects its pose on them (the app's camera panel). No UI imports.
"""
