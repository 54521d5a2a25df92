"""Reproduction of the paper's results (``python -m drillsim_ros reproduce``)."""
