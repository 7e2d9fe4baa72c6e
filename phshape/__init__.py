"""phshape: backbone shapes and kinematics of soft continuum arms from motion-capture takes.

API map
-------
phshape.curves        curve families built from Hermite data (hermite, bezier, cubic-ph,
                      quintic-ph, arc); ``get_family(name)``, ``CURVE_FAMILIES``
phshape.geometry      quaternion algebra for PH preimages, frames (RMF), quadrature
phshape.kinematics    PH inverse/forward kinematics and the constant-curvature comparators
phshape.capture       the in-memory take (frames, rigid bodies, markers) in millimetres
phshape.io            Motive CSV and phshape Parquet readers/writers, run folders
phshape.config        robot/take configuration (TOML)
phshape.poses         capture + config -> per-frame boundary conditions in the base frame
phshape.sim           rod-mechanics simulator that makes sample takes
phshape.metrics       marker-distance errors and their summaries (thesis Tables 3.3, 3.5)
phshape.calibration   junction-point calibration (thesis 3.8) and its learned mappings
phshape.nn            small feed-forward networks (Levenberg-Marquardt, JSON storage)
phshape.loadmodel     loaded tip pose from the free-load pose and the mass (thesis 4.3)
phshape.chain         multi-link chains with C1/C0 joints (thesis ch. 5)
phshape.report        Markdown + self-contained HTML reports
phshape.pipeline      use cases behind the CLI commands

Conventions: lengths in millimetres, angles in radians inside the library; arrays are batch
first ``(n_frames, ...)`` with components last.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
