"""A pytest plugin: each test's CPU time, its own process's and that of the processes it waited for.

On a shared machine a test's wall time says more about the others' load than about the test;
its CPU time much less so. ``python -m pytest -p helpers.cpu_times`` with ``PHCTL_TEST_CPU_LOG``
set to a file appends a line per test to it (``seconds<TAB>node id``: setup, call and teardown
together, every thread of the worker, and the children it waited for, which are the phctl
processes a test runs); xdist's workers append to the same file. benchmarks/suite_time.py uses it.
"""

from __future__ import annotations

import os
import resource

import pytest


def _cpu_seconds() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    start = _cpu_seconds()
    yield
    log = os.environ.get("PHCTL_TEST_CPU_LOG")
    if log:
        with open(log, "a") as f:
            f.write(f"{_cpu_seconds() - start:.3f}\t{item.nodeid}\n")
