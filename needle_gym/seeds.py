"""Seed ranges: the one home of which seeds train, which select or tune, and which test.

Every env run is reset with one integer seed; the ranges below never overlap (``tests/test_seeds.py`` checks it,
and that the trainer, the checkpoint selection and the tuning draw only from their own range):

* :data:`TEST_SEEDS` ``0 .. 4999``: the studies' and evaluation tables' runs (run i of a table uses seed i). Nothing
  that trains, selects a checkpoint or tunes a gain or a filter may use them.
* :data:`VALIDATION_SEEDS` ``5000 .. 5499``: tuning of the model-based baselines and of the filter presets.
* :data:`SELECTION_SEEDS` ``100_000 .. 100_999``: RL checkpoint selection (the evaluation callback's episodes).
* :func:`training_seed`: RL training, ``1_000_000 + 10_000 * run_seed``; env i of a training run starts at that
  seed + i and SB3 advances it per episode, so a run with up to 10,000 envs x episodes stays in
  ``1_000_000 .. 1_000_000 + 10_000 * (run_seed + 1) - 1``.
"""

from __future__ import annotations

__all__ = ["TEST_SEEDS", "VALIDATION_SEEDS", "SELECTION_SEEDS", "TRAINING_SEED_BASE", "TRAINING_SEED_STRIDE",
           "training_seed", "check_disjoint"]

TEST_SEEDS = range(0, 5000)
VALIDATION_SEEDS = range(5000, 5500)
SELECTION_SEEDS = range(100_000, 101_000)
TRAINING_SEED_BASE = 1_000_000
TRAINING_SEED_STRIDE = 10_000


def training_seed(run_seed: int) -> int:
    """The first env seed of the RL training run with seed ``run_seed`` (an int >= 0)."""
    if isinstance(run_seed, bool) or not isinstance(run_seed, int) or run_seed < 0:
        raise ValueError(f"run_seed must be an int >= 0, got run_seed={run_seed!r}")
    return TRAINING_SEED_BASE + TRAINING_SEED_STRIDE * run_seed


def check_disjoint(name: str, seeds, forbidden=TEST_SEEDS) -> None:
    """Raise ``ValueError`` if any seed of ``seeds`` (an iterable of ints) lies in ``forbidden`` (a range)."""
    bad = [s for s in seeds if s in forbidden]
    if bad:
        raise ValueError(f"{name} uses seeds {bad[:5]}{'...' if len(bad) > 5 else ''} of the reserved range "
                         f"{forbidden.start}..{forbidden.stop - 1}; use seeds outside it")
