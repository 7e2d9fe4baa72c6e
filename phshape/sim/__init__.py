"""Rod-mechanics simulator of a two-section soft arm (CBHA) and its simulated Motive takes.

No curve model is used to make shapes: they are static equilibria of a Kirchhoff rod, an
independent ground truth for the methods phshape evaluates.

Modules
-------
rod
    ``RodParams``, ``solve_equilibrium`` (batched shooting, numpy/scipy only), ``Equilibrium``.
cbha
    ``SimulatorSettings``: ``[robot]`` + ``[simulator]`` TOML -> rod parameters; the pressure ->
    extension / intrinsic-curvature map (``rod_inputs``).
scenes
    Input sequences: ``trajectory``, ``workspace`` (4^6 grid), ``random``.
take
    ``simulate_take``: shapes -> markers, fitted rigid bodies, noise, occlusions, tube lengths.
output
    ``write_take``: take.csv (Motive 1.23), lengths.csv, truth.parquet, truth_frames.parquet,
    config.toml, written atomically as a folder (imports pandas/pyarrow lazily).
"""
