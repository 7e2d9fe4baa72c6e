"""phshape: backbone shapes and kinematics of soft continuum arms from motion-capture takes.

Python API (docs/api.md has a worked example)
---------------------------------------------
read_take(path)                     a take (Motive CSV, C3D, phshape Parquet) in memory, mm
load_config(path)                   the robot/take config (TOML)
compute_poses(take, cfg)            per-frame base/tip poses and tracked levels, base frame
reconstruct(poses, cfg, family=)    a Shapes object: .sample(n), .length(), .to_dataframe()
compare_curves(take)                the tables of ``phshape compare-curves`` as DataFrames
ik(take, methods=), fk(take, ...)   the tables of ``phshape ik`` / ``phshape fk``
plot_backbones(shapes, poses)       a matplotlib Figure of some frames' backbones
stream(source, cfg, family=)        per-frame shapes from a live capture or a replayed take
                                    (docs/live.md)

Package map (docs/architecture.md: the parts, the arrows, the rules)
--------------------------------------------------------------------
phshape.geometry      quaternions, frames (RMF), quadrature, the Bernstein/Bezier kernels
phshape.curves        curve families built from Hermite data; ``get_family(name)``
phshape.take          the take in memory, the config, poses, chains, marker-distance metrics
phshape.learn         small networks, the junction calibration, the load model
phshape.kinematics    PH IK/FK, constant curvature, tubes, hybrid, rod statics
phshape.sim           the rod-mechanics simulator (in memory)
phshape.io            readers and writers (Motive CSV, C3D, Parquet, JSON models), reports
phshape.plot          figures
phshape.pipeline      the use cases behind the commands
phshape.live          live shapes: NatNet and replay sources, publish, record, view
phshape.cli           the commands

Conventions: lengths in millimetres, angles in radians inside the library; arrays are batch
first ``(n_frames, ...)`` with components last.
"""

from phshape.version import __version__

__all__ = [
    "__version__",
    "compare_curves",
    "compute_poses",
    "fk",
    "ik",
    "load_config",
    "plot_backbones",
    "read_take",
    "reconstruct",
    "stream",
]

_API = set(__all__) - {"__version__"}


def __getattr__(name: str):
    # The API is loaded on first use (PEP 562): importing it eagerly costs every command
    # ~0.65 s of CPU at start-up (pandas, matplotlib and the pipeline), measured with
    # `python -X importtime -c "import phshape.api"` against `import phshape.cli`.
    if name in _API:
        from phshape import api

        return getattr(api, name)
    raise AttributeError(f"module 'phshape' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The API with the module's own names: ``dir(phshape)`` shows what a notebook can call,
    without importing it."""
    return sorted(set(globals()) | _API)
