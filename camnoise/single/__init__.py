"""NLF from one image: segmentation, the MAP fit (Liu et al. 2006), the posterior.

One job per module, imports pointing down this list:

* :mod:`~camnoise.single.threads` — one BLAS thread around small-matrix work;
* :mod:`~camnoise.single.likelihood` — Mills ratio and curve interpolation;
* :mod:`~camnoise.single.blocks` — polynomial fits over blocks from integral images;
* :mod:`~camnoise.single.texture` — texture shared by the colour channels;
* :mod:`~camnoise.single.segment` — noise samples from an image (§4.1);
* :mod:`~camnoise.single.examine` — adaptive tiles of large images;
* :mod:`~camnoise.single.options` — :class:`EstimateOptions`, every setting once;
* :mod:`~camnoise.single.envelope` — the lower envelope (§4.2);
* :mod:`~camnoise.single.mapfit` — the MAP problem (eqs. 9–13) and :class:`MapFit`;
* :mod:`~camnoise.single.abscissa`, :mod:`~camnoise.single.problem`,
  :mod:`~camnoise.single.extrapolate` — the problem assembled, outside the data;
* :mod:`~camnoise.single.confidence` — how far an estimate can be trusted (texture vs noise);
* :mod:`~camnoise.single.estimate` — :func:`estimate_nlf`;
* :mod:`~camnoise.single.sampler`, :mod:`~camnoise.single.posterior` —
  :func:`sample_posterior` on the estimate's fit.

Defaults and their measured reasons: ``docs/single-image-estimator.md``.
"""
