"""phshape.curves."""
