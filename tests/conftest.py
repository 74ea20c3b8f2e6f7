"""Test-suite settings: hypothesis runs derandomized by default, so the suite gives the same result on every run
(CI included); ``pytest --hypothesis-profile=explore`` searches with fresh random examples instead."""

from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile("default")
