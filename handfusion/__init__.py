"""handfusion: self-calibrating multi-sensor 3D hand tracking and hand modelling."""

__version__ = "0.1.0"
