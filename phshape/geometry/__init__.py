"""phshape.geometry."""
