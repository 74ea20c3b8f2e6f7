"""Loading a saved policy's network and normalisation for :class:`~needle_gym.controllers.policy.PolicyController`:
from data only (:mod:`needle_gym.controllers.policy_data`, nothing runs) or, trusted, from SB3's pickled files."""

from __future__ import annotations

import os
import pickle

from .policy_data import load_network, network_path
from .policy_file import Normalization, read_normalization

__all__ = ["normalization_of", "load_data_only", "load_pickled"]


def normalization_of(vecnormalize) -> Normalization:
    """The :class:`~needle_gym.controllers.policy_file.Normalization` of a ``VecNormalize`` (or anything with
    ``obs_rms``,
    ``clip_obs``, ``epsilon``) or of the path of its pickle."""
    vn = vecnormalize
    if isinstance(vn, (str, os.PathLike)):
        if not os.path.exists(vn):
            raise ValueError(f"vecnormalize={str(vn)!r}: no such file (the VecNormalize statistics, a .pkl)")
        with open(vn, "rb") as f:
            vn = pickle.load(f)  # noqa: S301 (the caller's own VecNormalize.save)
    if not all(hasattr(vn, k) for k in ("obs_rms", "clip_obs", "epsilon")):
        raise ValueError(f"vecnormalize must be a VecNormalize, the path of its .pkl or None, got {vecnormalize!r}")
    return Normalization(obs_rms=vn.obs_rms, norm_obs=bool(getattr(vn, "norm_obs", True)),
                         clip_obs=float(vn.clip_obs), epsilon=float(vn.epsilon))


def load_data_only(path: str, paths: tuple, rec, normalized: bool, device: str):
    """``(model, (mean, var, clip, eps))`` from the record's ``network`` and ``<stem>.weights.npz`` (no code runs);
    ``paths``: the policy's ``(zip, normalisation, json)`` paths."""
    json_path = paths[2]
    network = rec.meta.get("network")
    if network is None:
        raise ValueError(f"{json_path} names no data-only weights ('network', <stem>.weights.npz): this "
                         "policy exists only as SB3's .zip / .vecnormalize.pkl, which run code when loaded; "
                         "convert it (needle_gym.controllers.policy_file.convert_policy) or pass "
                         "trusted=True for a file you trust")
    stem = json_path[: -len(".json")]
    model, norm = load_network(stem, rec.algo, network)
    if normalized and (norm is None or norm[0] is None):
        raise ValueError(f"{json_path} says its observations were normalised (normalize.norm_obs) but "
                         f"{network_path(stem)} holds no statistics")
    return model, (norm if norm is not None else (None, None, 10.0, 1e-8))


def load_pickled(path: str, paths: tuple, rec, normalized: bool, device: str):
    """``(model, (mean, var, clip, eps))`` from SB3's ``.zip`` and the ``.vecnormalize.pkl`` (``trusted=True``:
    unpickling RUNS CODE)."""
    import stable_baselines3 as sb3

    zip_path, norm_path, json_path = paths
    if not os.path.exists(zip_path):
        raise ValueError(f"no saved policy at {path!r}: {zip_path} is missing")
    algo = getattr(sb3, rec.algo, None)
    if algo is None:
        import sb3_contrib  # pragma: no cover - optional

        algo = getattr(sb3_contrib, rec.algo)
    model = algo.load(zip_path, device=device)
    mean = var = None
    clip, eps = 10.0, 1e-8
    norm = read_normalization(path)
    if norm is None and normalized:
        raise ValueError(f"{json_path} says its observations were normalised (normalize.norm_obs) but "
                         f"{norm_path} is missing")
    if norm is not None:
        if norm.norm_obs:
            mean, var = norm.obs_rms.mean, norm.obs_rms.var
        clip, eps = norm.clip_obs, norm.epsilon
    return model, (mean, var, clip, eps)
