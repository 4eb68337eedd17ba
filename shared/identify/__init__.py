"""Identification and diagnosis from data: the motor and pendulum parameters from
recorded runs, the Furuta identification of seed 001 ch. 3, the diagnosis that names a
missing physical effect, and their reports.

Modules: ``fitting``, ``motor``, ``motor_experiment``, ``motor_figures``, ``pendulum``,
``furuta``, ``diagnose`` (a package: data, localisation, candidates, result, report,
excitation), ``simulate``, ``report``.

May import: every layer below it: :mod:`pendulab.logs`, :mod:`pendulab.safety`,
:mod:`pendulab.wire`, :mod:`pendulab.control`, :mod:`pendulab.sensing`,
:mod:`pendulab.plant`, :mod:`pendulab.common`.
"""
