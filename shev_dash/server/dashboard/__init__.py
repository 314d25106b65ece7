"""The live dashboard (`app.Dashboard`) and its panels."""

from .app import Dashboard

__all__ = ["Dashboard"]
