"""phshape.plot."""
