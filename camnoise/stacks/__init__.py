"""NLF from exposure stacks: accumulation, corrections, EMVA 1288, calibration sessions."""
