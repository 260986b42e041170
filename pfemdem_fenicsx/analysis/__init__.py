"""Measurements made on a run's outputs: wave fronts, Froude numbers and regimes, and the
driver of studies that run several cases."""
