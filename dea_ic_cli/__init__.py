"""dea-ic: robust interaction control of dielectric elastomer actuators (Rizzello et al., 2018)."""

__version__ = "0.1.0"
