"""The camera model: response curves (DoRF), the CCD simulator with its exact NLF, the prior.

"Liu et al. 2006" in this package is C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang,
"Noise Estimation from a Single Image", CVPR 2006, doi:10.1109/CVPR.2006.207.
"""
