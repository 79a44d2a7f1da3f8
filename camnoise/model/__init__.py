"""The camera model: response curves (DoRF), the CCD simulator with its exact NLF, the prior."""
