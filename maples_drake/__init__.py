"""MAPLES shared autonomy (model-based assistive policy learning) as a Drake systems diagram."""

__version__ = "0.1.0"
