"""ehss-rt: a real-time position controller service for electro-hydraulic servo systems."""

__version__ = "0.1.0"
