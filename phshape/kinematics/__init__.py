"""phshape.kinematics."""
