"""The simulated lab: coils, catheter (the reference rod), fixtures with force sensors, cameras."""
