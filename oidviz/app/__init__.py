"""The oidviz browser app: viser GUI, rerun logging, curation project file.

The only package of oidviz that imports viser or rerun. Modules:

* :mod:`oidviz.app.compute` -- the one adapter to the numerical core (``oidviz.insect``).
* :mod:`oidviz.app.worker` -- one compute thread, latest request per channel wins.
* :mod:`oidviz.app.project` -- ``<dataset>.oidviz.json``, atomic writes, one lock.
* :mod:`oidviz.app.rr_session` -- the rerun recording (``.rrd`` + loopback gRPC, web viewer).
* :mod:`oidviz.app.blueprint` -- the viewer's layout and the entity names it queries.
* :mod:`oidviz.app.rr_log` -- every ``log_*`` function: what is logged where, and why.
* :mod:`oidviz.app.rr_figures` -- the Fig 14 (micro-quadrotor) and Fig 15 (population) pages.
* :mod:`oidviz.app.rr_text` -- the markdown those views show (values tab, reports).
* :mod:`oidviz.app.scene` -- the viser 3D fly (body, wings, stroke plane, tip paths).
* :mod:`oidviz.app.server` -- :class:`~oidviz.app.server.App`, one GUI per browser tab.
* :mod:`oidviz.app.client` -- :class:`~oidviz.app.client.ClientUI`, the widgets of one tab.
* :mod:`oidviz.app.trials_tab`, :mod:`oidviz.app.microquad_tab`,
  :mod:`oidviz.app.population_tab` -- the Trials tab's layout, the Micro-quadrotor (Fig 14)
  and Population (Fig 15) tabs.
* :mod:`oidviz.app.pipeline` -- one recompute, fast stages first (:func:`run_analysis`).
* :mod:`oidviz.app.status` -- what the panels say, and the checks on what a user types.

Start it with ``oidviz serve [DATASET]`` (:mod:`oidviz.commands.serve`).
"""
