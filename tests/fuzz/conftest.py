"""Hypothesis profiles of the fuzz tests, chosen with ``HYPOTHESIS_PROFILE`` (``ci`` when unset).

``ci`` is what ``make test`` runs: derandomized (the same examples on every machine and every run,
so a failure in CI is a failure on a laptop), no example database (nothing written, nothing
replayed from an earlier run), a modest number of examples per reader so that the whole folder stays
within the suite's time budget, and a deadline generous enough for a loaded two-core machine; the
hard per-example bounds are ``tests.fuzz.bounds``'. ``release`` is the long random run before a
release (``tests/fuzz/README.md``).
"""

from __future__ import annotations

import os
from datetime import timedelta

from hypothesis import HealthCheck, settings

CI_EXAMPLES = 25
"""Examples per fuzz test in the ci profile; tests of cheap readers ask for a multiple (``examples``)."""

settings.register_profile(
    "ci", derandomize=True, database=None, max_examples=CI_EXAMPLES, deadline=timedelta(seconds=3),
    print_blob=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile(
    "release", derandomize=False, database=None, max_examples=100 * CI_EXAMPLES, deadline=timedelta(seconds=5),
    print_blob=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
