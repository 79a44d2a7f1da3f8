"""NLF from one image: the MAP estimate of Liu et al. 2006 and its posterior bands.

:func:`~camnoise.single.estimate.estimate_nlf` and
:func:`~camnoise.single.posterior.sample_posterior`; defaults and their measured
reasons: ``docs/single-image-estimator.md``.
"""
