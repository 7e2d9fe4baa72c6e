"""phshape.io."""
