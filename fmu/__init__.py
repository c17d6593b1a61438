"""FMU export, imported as ``cosim.fmu``."""
