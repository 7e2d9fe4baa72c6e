"""The take in memory: the capture, the robot config, per-frame poses and tracked levels, chains
as a model, and marker-distance metrics. Arrays in, arrays out: nothing here reads a file."""
