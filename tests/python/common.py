"""Shared by the Python plant's integration tests: paths, tests/e2e's helpers and the verdict."""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "tests", "e2e"))
sys.path.insert(0, os.path.join(ROOT, "python"))
EXAMPLE = os.path.join(ROOT, "examples", "python_plant.py")
STATUS = "aemc/v1/plant/cil1/status"

import loop  # noqa: E402,F401  (re-exported)
from loop import Check  # noqa: E402,F401


def verdict(check):
    """Exit code of a test: 1 and a count if any check failed."""
    if check.failures:
        print("FAIL: %d checks" % len(check.failures))
        return 1
    print("OK")
    return 0
