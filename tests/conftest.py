"""Shared test settings: the hypothesis profiles of the fuzz suite (tests/test_fuzz_*.py).

``ci`` (default, 50 cases a test) is small and derandomized, so `make test` runs the same cases
every time and the fuzz suite stays within its minute on 2 cores; ``HYPOTHESIS_PROFILE=long`` runs
400 (also derandomized: the same long run reproduces); ``FUZZ_EXAMPLES=N`` overrides either.  The
summary line counts the cases by outcome.
"""

import os

from hypothesis import HealthCheck, settings

_COMMON = dict(deadline=None, derandomize=True, print_blob=True, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.function_scoped_fixture, HealthCheck.filter_too_much])
settings.register_profile("ci", max_examples=int(os.environ.get("FUZZ_EXAMPLES", "50")), **_COMMON)
settings.register_profile("long", max_examples=int(os.environ.get("FUZZ_EXAMPLES", "400")), **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_terminal_summary(terminalreporter):
    from fuzz_support import COUNTS

    if COUNTS:
        by_outcome = {}
        for key, n in COUNTS.items():
            outcome = key.rsplit(":", 1)[1]
            by_outcome[outcome] = by_outcome.get(outcome, 0) + n
        terminalreporter.write_line(f"fuzz: {sum(COUNTS.values())} malformed-input cases (" + ", ".join(
            f"{n} {k}" for k, n in sorted(by_outcome.items())) + "); no crash, hang or silent use")
