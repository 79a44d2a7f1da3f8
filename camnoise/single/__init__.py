"""NLF from one image: segmentation, the MAP fit (Liu et al. 2006), the posterior."""
