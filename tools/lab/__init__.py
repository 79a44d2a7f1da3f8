"""The lab beside the camnoise product: what builds its data and measures its figures.

Used by the scripts in ``tools/`` (``python tools/x.py`` puts ``tools/`` first on
``sys.path``) and by the tests (pytest's ``pythonpath`` adds ``tools/``).  It uses
camnoise's public API only and never assigns to a camnoise module; the package
never imports it.

Modules
-------
blas        one BLAS thread (import before numpy)
files       atomic writes and JSON of numpy values
protocols   the accuracy protocols (Table 1, real pairs), their cases, timing
peers       other published estimators (skimage, Colom-Buades) as plain functions
baselines   constant-parameter filters the adaptive ones are compared with
montecarlo  Monte Carlo measurements of the simulated camera's NLF
prior_build training curves and PCA of the shipped prior
processing  in-camera processing simulator and its measured truth
synthetic   simulated raw flat-field stacks and photon-transfer series
"""
