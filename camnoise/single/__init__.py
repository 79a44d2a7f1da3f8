"""NLF from one image: the MAP estimate of Liu et al. 2006 and its posterior bands.

:func:`~camnoise.single.estimate.estimate_nlf` takes an
:class:`~camnoise.single.options.EstimateOptions` through four steps, each
returning a named result: noise samples from polynomial fits over blocks
(``segment``), their lower envelope per intensity bin (``envelope``), the MAP
curve under the PCA prior carried outside the data (``extrapolate``, solving
``mapfit``'s problem), and the processed-noise correction (``processed``).
:func:`~camnoise.single.posterior.sample_posterior` samples the estimate's MAP
problem (``sampler``) and widens the draws by a calibrated band model
(``bands``).  Defaults and their measured reasons: ``docs/single-image-estimator.md``.
"""
