"""canmass — online vehicle-mass estimation from CAN with noise-scaled incremental TLS."""

__version__ = "0.1.0"
