"""The validation harness: analytic models against the Monte Carlo reference ``tm_core.mc``.

One set of machinery under two front ends:

* ``layertm validate`` (:mod:`service.report`): fresh mc runs on a few stacks, written up as
  ``report.md``, plots and ``results.json``;
* ``scripts/accuracy_study.py`` (:mod:`service.validation.study`): the suite plus random stacks
  against a cache of high-sample mc values, ablations of tmx, and the golden file of
  ``tests/tm_core/test_tmx.py``.

Modules: :mod:`~service.validation.stacks` (suite, random and Fig. 1 stacks, stack classes,
in-plane directions), :mod:`~service.validation.reference` (mc runs and their cache),
:mod:`~service.validation.metrics` (lobe-shape and reciprocity errors),
:mod:`~service.validation.evaluate` and :mod:`~service.validation.summary` (the report's
measurements), :mod:`~service.validation.markdown` and :mod:`~service.validation.plots` (its
output), :mod:`~service.validation.study` (the study). docs/validation.md describes what each
comparison measures.
"""
