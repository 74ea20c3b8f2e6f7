"""Test-suite settings: hypothesis runs derandomized by default, so the suite gives the same result on every run
(CI included); ``pytest --hypothesis-profile=explore`` searches with fresh random examples instead. And the one Ray
cluster that the Ray tests share (``ray_cluster``)."""

import pytest
from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile("default")


@pytest.fixture(scope="session")
def ray_cluster(tmp_path_factory):
    """The Ray drivers that the collected test modules declared (``register_driver`` of
    tests/support/ray_namespace.py), run once on one two-node cluster in a loopback-only namespace:
    ``{name: (completed process, its folder)}``."""
    from ray_namespace import run_registered

    return run_registered(tmp_path_factory.mktemp("ray_cluster"))
