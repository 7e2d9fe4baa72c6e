"""``phshape live``: the arm's shape at the mocap rate from a running capture (docs/live.md).

Public API: :func:`stream` (``for shape in stream(source, cfg, family=...)``), :func:`run_live`
(the CLI's use case), :func:`assemble` (finish a killed recording), :class:`LiveShape`.
"""

from phshape.live.record import assemble
from phshape.live.session import LiveShape, run_live, stream

__all__ = ["stream", "run_live", "assemble", "LiveShape"]
