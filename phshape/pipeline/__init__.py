"""Use cases behind the commands, one module each; :mod:`phshape.pipeline.common` holds what they
share (take resolution, curve building, manifests, the parallel runner). No printing: progress
goes through a callback."""
