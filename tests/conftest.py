"""Test-suite settings: hypothesis runs derandomized by default, so the suite gives the same result on every run
(CI included); ``pytest --hypothesis-profile=explore`` searches with fresh random examples instead. And the work
started in the background as soon as the tests are collected: the test modules' jobs (tests/support/background.py)
and the one Ray cluster that the Ray tests share (``ray_cluster``), which run last."""

import os
import shutil
import tempfile

import pytest
from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile("default")


def pytest_configure(config):
    """SB3 makes a log folder in the system's temp dir at every ``learn`` unless ``SB3_LOGDIR`` names one: the
    suite's go to one folder of its own (the background jobs' processes inherit it), removed at the end."""
    if "SB3_LOGDIR" not in os.environ:
        config._sb3_logdir = os.environ["SB3_LOGDIR"] = tempfile.mkdtemp(prefix="needle-gym-tests-sb3-")


def pytest_unconfigure(config):
    folder = getattr(config, "_sb3_logdir", None)
    if folder is not None:
        os.environ.pop("SB3_LOGDIR", None)
        shutil.rmtree(folder, ignore_errors=True)


def pytest_collection_modifyitems(session, config, items):
    """The tests that wait for a background job (marked ``background``) after the others, and the Ray tests last
    (each group in its collected order): their jobs run meanwhile, so they wait for them as little as possible."""
    def group(item):
        return 2 if item.get_closest_marker("ray") else 1 if item.get_closest_marker("background") else 0

    items.sort(key=group)  # stable: the collected order within a group


def pytest_collection_finish(session):
    """Start the background jobs (tests/support/background.py) of the collected test modules, then, if any
    collected test is a Ray test, the shared cluster's drivers: in one thread, in their own processes (mostly on
    the core that the single-process suite leaves idle) while the other tests run; each test waits for its own."""
    import background

    extra = []
    if any(item.get_closest_marker("ray") for item in session.items):
        from ray_namespace import run_registered

        extra.append(("ray-cluster", run_registered))
    background.start({item.path for item in session.items}, extra=extra)


def pytest_sessionfinish(session, exitstatus):
    import background

    background.finish()


@pytest.fixture(scope="session")
def ray_cluster():
    """The Ray drivers that the collected test modules declared (``register_driver`` of
    tests/support/ray_namespace.py), run once on one two-node cluster in a loopback-only namespace:
    ``{name: (completed process, its folder)}``; started when the tests were collected."""
    import background
    from ray_namespace import run_registered

    return background.result("ray-cluster", run_registered)
