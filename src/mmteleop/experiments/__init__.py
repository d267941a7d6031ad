"""Experiments (layer 6): the thesis cases, metrics of a run and its report."""
