"""Deterministic hypothesis profile for the property tests."""

from hypothesis import HealthCheck, settings

settings.register_profile(
    "phshape",
    derandomize=True,
    max_examples=12,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    print_blob=True,
    database=None,
)
settings.load_profile("phshape")
