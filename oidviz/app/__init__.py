"""The oidviz browser app: viser GUI, rerun logging, curation project file.

The only package of oidviz that imports viser or rerun. Modules:

* :mod:`oidviz.app.compute` -- the one adapter to the numerical core (``oidviz.insect``).
* :mod:`oidviz.app.worker` -- one compute thread, latest request per channel wins.
* :mod:`oidviz.app.project` -- ``<dataset>.oidviz.json``, atomic writes, one lock.
* :mod:`oidviz.app.rr_log` -- the rerun session, every ``log_*`` function, the blueprint.
* :mod:`oidviz.app.scene` -- the viser 3D fly (body, wings, stroke plane, tip paths).
* :mod:`oidviz.app.server` -- :class:`~oidviz.app.server.App`, one GUI per browser tab.

Start it with ``oidviz serve [DATASET]`` (:mod:`oidviz.commands.serve`).
"""
