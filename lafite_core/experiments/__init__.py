"""Experiments on top of training: ``lafite compare`` (local or Ray) and ``lafite judge-bench``."""
