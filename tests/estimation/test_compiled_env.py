"""The env's filter on the compiled kernel: every preset with and without the curvature state, equal to the generic
code in the env; a vector env's rows equal single envs bit for bit; importing needle_gym compiles nothing; numba's
cache falls back to a writable folder where the package's folder cannot take one."""

import os
import shutil
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import needle_gym  # noqa: F401  (registers the envs)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository


@pytest.mark.parametrize("aug", [False, True], ids=["n=3", "n=4"])
@pytest.mark.parametrize("flt", ["ukf", "svd-ukf", "aukf", "asvd-ukf", "robust-ukf"])
def test_the_env_filter_runs_on_the_kernel_and_equals_the_generic_code(flt, aug):
    kw = dict(obs_mode="estimate", filter=flt, estimate_curvature=aug, scenario="outliers-dropouts")
    a = gym.make("NeedleSteering-v0", **kw)
    b = gym.make("NeedleSteering-v0", filter_options={"compiled": None}, **kw)
    assert a.unwrapped.estimator.filter.compiled_kernel is not None
    assert b.unwrapped.estimator.filter.compiled_kernel is None
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(150):
        act = rng.uniform(-1, 1, size=1).astype(np.float32)
        oa, _, ta, tra, ia = a.step(act)
        ob, _, tb, trb, ib = b.step(act)
        np.testing.assert_allclose(ia["estimate"], ib["estimate"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ia["estimate_cov"], ib["estimate_cov"], rtol=1e-12, atol=1e-12)
        assert (ta, tra) == (tb, trb)
        if ta or tra:
            break


def test_a_vector_env_row_is_a_single_env_bit_for_bit():
    kw = dict(obs_mode="estimate", filter="robust-ukf", estimate_curvature=True)
    vec = gym.make_vec("NeedleSteering-v0", num_envs=3, vectorization_mode="vector_entry_point", **kw)
    one = gym.make("NeedleSteering-v0", **kw)
    assert vec.unwrapped.estimator.filter.compiled_kernel is not None
    vec.reset(seed=[5, 6, 7])
    one.reset(seed=6)
    for _ in range(60):
        act = np.full((3, 1), 0.3, np.float32)
        vo, *_, vi = vec.step(act)
        oo, *_, oi = one.step(act[1])
        assert vi["estimate"][1].tobytes() == oi["estimate"].tobytes()


def _run(code, env=None):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, cwd="/")


def test_importing_needle_gym_imports_no_numba():
    r = _run("""
        import sys
        import needle_gym, needle_gym.filters
        assert "numba" not in sys.modules, "numba imported"
        assert "needle_gym.estimation.compiled_model" not in sys.modules
    """)
    assert r.returncode == 0, r.stderr


def test_numba_caches_elsewhere_when_the_package_folder_takes_no_cache(tmp_path):
    """A copy of the package whose kernel folder cannot hold ``__pycache__`` (a file of that name: root ignores
    read-only permissions): numba's cache locator falls back to the user's cache directory (here under HOME)."""
    pkg = tmp_path / "site"
    skip = shutil.ignore_patterns("__pycache__", "*.zip", "*.npz", "*.pkl")
    shutil.copytree(os.path.join(ROOT, "needle_gym"), pkg / "needle_gym", ignore=skip)
    for name in ("filters", "controllers"):  # the installed layout (pyproject's package-dir)
        shutil.copytree(os.path.join(ROOT, name), pkg / "needle_gym" / name, ignore=skip, dirs_exist_ok=True)
    for d in ("estimation", "filters"):
        (pkg / "needle_gym" / d / "__pycache__").write_text("not a folder")
    home = tmp_path / "home"
    home.mkdir()
    r = _run(f"""
        from needle_gym.estimation import compiled_model as cm
        from needle_gym.filters import compiled
        assert cm.__file__.startswith({str(pkg)!r}) and compiled.__file__.startswith({str(pkg)!r}), cm.__file__
        path = cm.steps._cache._cache_path
        assert not path.startswith({str(pkg)!r}) and path.startswith({str(home)!r}), path
        print(path)
    """, env={"HOME": str(home), "XDG_CACHE_HOME": str(home / ".cache"), "NUMBA_CACHE_DIR": "", "PYTHONPATH": str(pkg)})
    assert r.returncode == 0, r.stderr


def test_the_single_envs_float_paths_equal_the_array_paths():
    """observation_row and the curvature estimate of one env (Python floats) == the batched array forms, also for a
    curvature state run past exp's range."""
    from needle_gym.estimation.estimator import EnvEstimator

    env = gym.make("NeedleSteering-v0", obs_mode="estimate", filter="robust-ukf", estimate_curvature=True)
    env.reset(seed=1)
    for _ in range(20):
        env.step(np.array([0.4], np.float32))
    est = env.unwrapped.estimator
    for lk in (None, 800.0, float("nan")):
        if lk is not None:
            est.filter.x = est.filter.x.copy()
            est.filter.x[0, 3] = lk
        np.testing.assert_array_equal(est.observation_row(False), est.observation(False)[0])
        with np.errstate(over="ignore", invalid="ignore"):
            np.testing.assert_array_equal(est.curvature_estimate, EnvEstimator.curvature_estimate.fget(
                type("Batch", (), {"batch_size": 2, "filter": est.filter})()))
            np.testing.assert_array_equal(est.curvature_estimate_sd, EnvEstimator.curvature_estimate_sd.fget(
                type("Batch", (), {"batch_size": 2, "filter": est.filter})()))


def test_the_compile_command_leaves_every_driver_in_numbas_cache(capsys):
    """``needle-gym compile`` (``make test`` runs it after installing): each driver has its one signature and an
    index file in the cache folder it prints; a driver's name outside DRIVERS is refused by name."""
    import glob

    from needle_gym import cli
    from needle_gym.estimation import compiled_model as cm

    assert cli.main(["compile"]) == 0
    out = capsys.readouterr().out
    folder = cm.steps._cache._cache_path
    assert f"numba's cache: {folder}" in out
    for name in cm.DRIVERS:
        assert f"{name}: " in out and len(getattr(cm, name).signatures) == 1
        assert glob.glob(os.path.join(folder, f"compiled_model.{name}-*.nbi")), name
    with pytest.raises(ValueError, match="driver must be one of"):
        cm.warm_cache("steps_fast")
