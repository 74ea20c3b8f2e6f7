"""Test-suite settings: hypothesis runs derandomized by default, so the suite gives the same result on every run
(CI included); ``pytest --hypothesis-profile=explore`` searches with fresh random examples instead. And the one Ray
cluster that the Ray tests share (``ray_cluster``), started in the background as soon as the tests are collected."""

import pytest
from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile("default")


#: the shared cluster's run, started in the background once the tests are collected (:func:`pytest_collection_finish`)
_CLUSTER: dict = {}


def pytest_collection_finish(session):
    """If any collected test is a Ray test, start the shared cluster's drivers at once, in a thread: they run in
    their own processes (mostly on the core the single-process suite leaves idle) while the other tests run, and
    the first Ray test waits for them. Their timeouts (minutes) leave room for the shared machine."""
    if not any(item.get_closest_marker("ray") for item in session.items):
        return
    import tempfile
    import threading

    from ray_namespace import run_registered

    root = tempfile.mkdtemp(prefix="needle-gym-ray-cluster-")

    def work():
        try:
            _CLUSTER["result"] = run_registered(root)
        except BaseException as err:  # handed to the Ray tests, which report it
            _CLUSTER["error"] = err

    _CLUSTER.update(root=root, thread=threading.Thread(target=work, name="ray-cluster", daemon=True))
    _CLUSTER["thread"].start()


def pytest_sessionfinish(session, exitstatus):
    import shutil

    if "thread" in _CLUSTER:
        _CLUSTER["thread"].join()
        shutil.rmtree(_CLUSTER["root"], ignore_errors=True)


@pytest.fixture(scope="session")
def ray_cluster(tmp_path_factory):
    """The Ray drivers that the collected test modules declared (``register_driver`` of
    tests/support/ray_namespace.py), run once on one two-node cluster in a loopback-only namespace:
    ``{name: (completed process, its folder)}``; started when the tests were collected, else here."""
    if "thread" not in _CLUSTER:
        from ray_namespace import run_registered

        return run_registered(tmp_path_factory.mktemp("ray_cluster"))
    _CLUSTER["thread"].join()
    if "error" in _CLUSTER:
        raise _CLUSTER["error"]
    return _CLUSTER["result"]
