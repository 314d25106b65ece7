"""shev-dash: real-time testing of series-hybrid energy-management strategies."""

__version__ = "0.1.0"
