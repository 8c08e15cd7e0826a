import pytest


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run tests marked slow (sweeps, soak runs)")


def pytest_collection_modifyitems(config, items):
    # No reruns: a flight in a test runs in lockstep on a virtual clock from a seed; the few
    # real-time tests assert only what a stall of the machine cannot change.
    if config.getoption("--run-slow"):
        return
    skip_slow = pytest.mark.skip(reason="slow: run with --run-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)
