"""Rod-mechanics simulator of a soft arm (the two-section CBHA, or N sections of M tubes or
tendons) and its simulated takes, in memory.

No curve model is used to make shapes: they are static equilibria of a Kirchhoff rod, an
independent ground truth for the methods phshape evaluates.

Modules
-------
The mechanics live in :mod:`phshape.kinematics` (``rod_statics``: ``solve_equilibrium``;
``actuation``: ``SimulatorSettings``, the pressure -> extension / curvature map and the tendon
tension -> moment map), which the solvers share.

scenes
    Input sequences: ``trajectory``, ``workspace`` (4^6 grid), ``random``; any N x M layout.
take
    ``simulate_take``: shapes -> markers, fitted rigid bodies, noise, occlusions, tube lengths.
chain
    ``simulate_chain``: the two-arm-rope closed loop of thesis 5.4.
describe
    ``config_text`` (a config that reads the take, Motive CSV or C3D) and ``take_metadata``.

No file IO here: :mod:`phshape.pipeline.simulate` writes the folders through :mod:`phshape.io`.
"""
