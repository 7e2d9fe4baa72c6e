"""Figure output options for the use cases (re-exported from :mod:`phshape.plot` for the CLI).

``FigureOptions(formats=("png", "svg"), dpi=200)``: the CLI builds it from ``--figure-format``
and ``--dpi`` and passes it to the use case (``figures=``), which passes it to every figure it
draws (``options=``).
"""

from __future__ import annotations

from phshape.plot import FORMATS, FigureOptions, parse_formats

__all__ = ["FORMATS", "FigureOptions", "parse_formats"]
