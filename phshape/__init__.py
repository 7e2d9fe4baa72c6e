"""phshape: backbone shapes and kinematics of soft continuum arms from motion-capture takes.

API map
-------
phshape.curves        curve families built from Hermite data (hermite, bezier, cubic-ph,
                      quintic-ph, arc); ``get_family(name)``, ``CURVE_FAMILIES``
phshape.geometry      quaternion algebra for PH preimages, frames (RMF), quadrature
phshape.kinematics    PH inverse/forward kinematics and the constant-curvature comparators
phshape.take.capture       the in-memory take (frames, rigid bodies, markers) in millimetres
phshape.io            Motive CSV and phshape Parquet readers/writers, run folders
phshape.take.config        robot/take configuration (TOML)
phshape.take.poses         capture + config -> per-frame boundary conditions in the base frame
phshape.sim           rod-mechanics simulator that makes sample takes
phshape.take.metrics       marker-distance errors and their summaries (thesis Tables 3.3, 3.5)
phshape.learn.calibration   junction-point calibration (thesis 3.8) and its learned mappings
phshape.learn.nn            small feed-forward networks (Levenberg-Marquardt, JSON storage)
phshape.learn.load_model     loaded tip pose from the free-load pose and the mass (thesis 4.3)
phshape.take.chain         multi-link chains with C1/C0 joints (thesis ch. 5)
phshape.io.report        Markdown + self-contained HTML reports
phshape.pipeline      use cases behind the CLI commands

Conventions: lengths in millimetres, angles in radians inside the library; arrays are batch
first ``(n_frames, ...)`` with components last.
"""

from phshape.version import __version__

__all__ = ["__version__"]
