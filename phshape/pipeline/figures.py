"""Figure output options for the use cases (re-exported from :mod:`phshape.plot` for the CLI).

``FigureOptions(formats=("png", "svg"), dpi=200)``; ``figure_output(options)`` is a context
manager: every figure saved inside it is written in those formats.
"""

from __future__ import annotations

from phshape.plot import FORMATS, FigureOptions, current_output, figure_output, parse_formats

__all__ = ["FORMATS", "FigureOptions", "current_output", "figure_output", "parse_formats"]
