"""Figures drawn from a run's saved data (layer 6): matplotlib, Agg backend, PNG."""
