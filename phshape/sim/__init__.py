"""phshape.sim."""
