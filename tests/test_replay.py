"""Prioritized replay: sum tree, sampling distribution, IS weights, generations, save/load, rate limiter."""

from __future__ import annotations

import dataclasses
import resource
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from common.config import ReplayConfig
from learner.replay import PrioritizedReplay, ReplayFileError, SamplesPerInsertLimiter, SumTree

REPO = Path(__file__).resolve().parents[1]


def transition_fields(k: int = 3) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """The learner's transition schema (SPEC section 4) without the batch axis."""
    obs = ((9, k, 16), np.dtype("<f4"))
    mask = ((9,), np.dtype("u1"))
    pad = ((k,), np.dtype("u1"))
    scalar_f4 = ((), np.dtype("<f4"))
    flag = ((), np.dtype("u1"))
    return {
        "obs": obs,
        "obs_mask": mask,
        "pad_mask": pad,
        "action": ((), np.dtype("<i8")),
        "reward": scalar_f4,
        "discount": scalar_f4,
        "next_obs": obs,
        "next_obs_mask": mask,
        "next_pad_mask": pad,
        "terminal": flag,
        "truncated": flag,
    }


FIELDS = transition_fields()


def make_batch(ids: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Random transitions whose ``reward`` is their id, so a slot's content can be identified."""
    batch = {}
    for name, (shape, dtype) in FIELDS.items():
        if dtype.kind == "f":
            batch[name] = rng.standard_normal((len(ids), *shape)).astype(dtype)
        else:
            batch[name] = rng.integers(0, 2, (len(ids), *shape)).astype(dtype)
    batch["reward"] = np.asarray(ids, dtype=np.float32)
    return batch


def make_replay(seed: int = 0, **overrides: object) -> PrioritizedReplay:
    cfg = dataclasses.replace(ReplayConfig(), **{"capacity": 16, **overrides})
    return PrioritizedReplay(cfg, FIELDS, seed=seed)


def stored_priorities(replay: PrioritizedReplay, raw: np.ndarray) -> np.ndarray:
    """What the replay should store for raw priorities: (|p| + eps) ** alpha."""
    return (np.abs(raw) + replay.cfg.priority_eps) ** replay.cfg.alpha


def brute_force_find(values: np.ndarray, prefix_sums: np.ndarray) -> np.ndarray:
    return np.searchsorted(np.cumsum(values), prefix_sums, side="right")


# --- SumTree -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("capacity", [1, 2, 7, 100, 1024])
def test_sum_tree_matches_brute_force(capacity: int) -> None:
    # Integer values keep every partial sum exact, so the tree and the brute force must agree to the bit,
    # including prefix sums that land exactly on a boundary and runs of zero leaves.
    rng = np.random.default_rng(capacity)
    tree = SumTree(capacity)
    reference = np.zeros(capacity)
    for _ in range(20):
        n = int(rng.integers(1, 3 * capacity + 2))
        indices = rng.integers(0, capacity, n)  # many duplicates
        values = rng.integers(0, 4, n).astype(float) * (rng.random(n) < 0.6)  # many zeros
        tree.update(indices, values)
        for i, v in zip(indices, values, strict=True):  # sequential writes: the last one wins
            reference[i] = v
        np.testing.assert_array_equal(tree.values, reference)
        assert tree.total == reference.sum()
        positive = reference[reference > 0]
        assert tree.min == (positive.min() if positive.size else np.inf)
        if reference.sum() == 0:
            continue
        targets = np.concatenate([rng.random(200) * reference.sum(), np.arange(int(reference.sum()))])
        found = tree.find(targets)
        np.testing.assert_array_equal(found, brute_force_find(reference, targets))
        assert np.all(reference[found] > 0)


def test_sum_tree_never_finds_a_zero_leaf_at_the_edges() -> None:
    tree = SumTree(8)
    tree.update(np.array([2, 5]), np.array([1.5, 2.5]))
    total = tree.total
    found = tree.find(np.array([-1.0, 0.0, total, np.nextafter(total, np.inf), 1e9]))
    np.testing.assert_array_equal(found, [2, 2, 5, 5, 5])


def test_sum_tree_float_sums_do_not_drift() -> None:
    rng = np.random.default_rng(1)
    tree = SumTree(1000)
    reference = np.zeros(1000)
    for _ in range(300):
        indices = rng.integers(0, 1000, 64)
        values = rng.random(64) ** 3 * 1e3
        tree.update(indices, values)
        for i, v in zip(indices, values, strict=True):
            reference[i] = v
    np.testing.assert_array_equal(tree.values, reference)
    assert tree.total == pytest.approx(reference.sum(), rel=1e-12)
    assert tree.min == reference[reference > 0].min()


@pytest.mark.parametrize(
    "indices, values",
    [([0], [-1.0]), ([0], [np.nan]), ([0], [np.inf]), ([8], [1.0]), ([-1], [1.0]), ([0, 1], [1.0])],
)
def test_sum_tree_rejects_bad_updates(indices: list[int], values: list[float]) -> None:
    tree = SumTree(8)
    tree.update(np.array([3]), np.array([2.0]))
    with pytest.raises(ValueError):
        tree.update(np.array(indices), np.array(values))
    assert tree.total == 2.0 and tree.values[3] == 2.0


def test_empty_sum_tree_refuses_to_search() -> None:
    with pytest.raises(ValueError, match="empty"):
        SumTree(4).find(np.array([0.0]))


# --- Sampling ------------------------------------------------------------------------------------------------


def chi_square(counts: np.ndarray, probabilities: np.ndarray) -> float:
    expected = probabilities * counts.sum()
    return float(((counts - expected) ** 2 / expected).sum())


def test_sampling_frequencies_follow_priority_to_the_alpha() -> None:
    n = 50
    replay = make_replay(seed=3, capacity=64, alpha=0.6)
    rng = np.random.default_rng(4)
    raw = rng.lognormal(0.0, 1.5, n)
    replay.add(make_batch(np.arange(n), rng), raw)
    counts = np.zeros(n)
    for _ in range(2000):
        np.add.at(counts, replay.sample(64).indices, 1)
    target = (raw + replay.cfg.priority_eps) ** 0.6
    # 0.999 quantile of chi-square with 49 degrees of freedom (stratified draws only make it smaller).
    threshold = 85.35
    assert chi_square(counts, target / target.sum()) < threshold
    # The check has power: the same counts are far from the un-tempered (alpha = 1) distribution.
    assert chi_square(counts, raw / raw.sum()) > 10 * threshold


def test_importance_weights_on_a_hand_made_case() -> None:
    eps = 1e-3
    replay = make_replay(capacity=8, alpha=1.0, priority_eps=eps, beta_start=0.5)
    stored = np.array([1.0, 2.0, 3.0, 4.0])
    replay.add(make_batch(np.arange(4), np.random.default_rng(0)), stored - eps)
    np.testing.assert_allclose(replay.priorities[:4], stored)
    sample = replay.sample(32)
    n, probabilities = 4, stored / stored.sum()
    formula = (n * probabilities) ** -0.5 / ((n * probabilities) ** -0.5).max()
    np.testing.assert_allclose(formula, [1.0, 2**-0.5, 3**-0.5, 0.5])
    np.testing.assert_allclose(sample.weights, formula[sample.indices], rtol=1e-6)
    assert sample.weights.dtype == np.float32
    assert set(sample.indices) == {0, 1, 2, 3}


def test_priorities_are_stored_as_abs_plus_eps_to_the_alpha() -> None:
    replay = make_replay(alpha=0.5, priority_eps=0.01)
    replay.add(make_batch(np.arange(3), np.random.default_rng(0)), np.array([0.0, -3.0, 8.0]))
    np.testing.assert_allclose(replay.priorities[:3], np.sqrt([0.01, 3.01, 8.01]))
    assert replay.max_priority == 8.0


def test_beta_anneals_linearly_between_its_end_points() -> None:
    replay = make_replay(alpha=1.0, priority_eps=1e-3, beta_start=0.4, beta_end=1.0, beta_updates=10)
    replay.add(make_batch(np.arange(2), np.random.default_rng(0)), np.array([1.0, 4.0]) - 1e-3)

    def weight_of_heavy_item() -> float:
        # Two strata over a total of 5: the second always lands on the item of priority 4.
        sample = replay.sample(2)
        assert sample.indices[1] == 1
        return float(sample.weights[1])

    assert replay.beta == pytest.approx(0.4)
    assert weight_of_heavy_item() == pytest.approx(4**-0.4, rel=1e-6)
    for _ in range(4):
        replay.sample(2)
    assert replay.beta == pytest.approx(0.7)
    for _ in range(5):
        replay.sample(2)
    assert replay.beta == pytest.approx(1.0)
    assert weight_of_heavy_item() == pytest.approx(0.25, rel=1e-6)
    for _ in range(10):
        replay.sample(2)
    assert replay.beta == pytest.approx(1.0)
    assert replay.sample_calls == 21 and replay.sampled == 42


def test_sampling_never_returns_an_empty_slot() -> None:
    replay = make_replay(capacity=100)
    replay.add(make_batch(np.arange(3), np.random.default_rng(0)), np.array([0.0, 5.0, 0.0]))
    indices = np.concatenate([replay.sample(64).indices for _ in range(50)])
    assert set(indices) == {0, 1, 2}


def test_sample_returns_copies_of_the_items() -> None:
    replay = make_replay()
    replay.add(make_batch(np.arange(4), np.random.default_rng(0)))
    sample = replay.sample(8)
    sample.items["reward"][:] = -1.0
    assert np.all(replay.sample(8).items["reward"] >= 0)


def test_sampling_an_empty_replay_is_refused() -> None:
    with pytest.raises(ValueError, match="empty"):
        make_replay().sample(4)


# --- Insertion -----------------------------------------------------------------------------------------------


def slot_ids(replay: PrioritizedReplay) -> np.ndarray:
    """The id (reward) held by each slot, read back through sampling."""
    sample = replay.sample(400)
    ids = np.full(replay.cfg.capacity, -1.0)
    ids[sample.indices] = sample.items["reward"]
    return ids


def test_ring_buffer_overwrites_the_oldest_and_wraps_within_a_call() -> None:
    rng = np.random.default_rng(0)
    replay = make_replay(capacity=5)
    np.testing.assert_array_equal(replay.add(make_batch(np.arange(3), rng), np.arange(3.0)), [0, 1, 2])
    np.testing.assert_array_equal(replay.add(make_batch(np.arange(3, 7), rng), np.arange(3.0, 7)), [3, 4, 0, 1])
    assert len(replay) == 5 and replay.cursor == 2
    np.testing.assert_array_equal(replay.generations, [2, 2, 1, 1, 1])
    np.testing.assert_array_equal(slot_ids(replay), [5, 6, 2, 3, 4])
    np.testing.assert_allclose(replay.priorities, stored_priorities(replay, np.array([5.0, 6, 2, 3, 4])))

    # A batch larger than the capacity keeps its newest rows, still in ring order.
    slots = replay.add(make_batch(np.arange(7, 19), rng), np.arange(7.0, 19))
    np.testing.assert_array_equal(slots, [4, 0, 1, 2, 3])
    np.testing.assert_array_equal(slot_ids(replay), [15, 16, 17, 18, 14])
    np.testing.assert_allclose(replay.priorities, stored_priorities(replay, np.array([15.0, 16, 17, 18, 14])))
    np.testing.assert_array_equal(replay.generations, [3, 3, 2, 2, 2])
    assert replay.cursor == (2 + 12) % 5 and len(replay) == 5 and replay.inserted == 19


def test_items_without_priorities_get_the_max_priority() -> None:
    replay = make_replay()
    rng = np.random.default_rng(0)
    replay.add(make_batch(np.arange(2), rng))
    np.testing.assert_allclose(replay.priorities[:2], stored_priorities(replay, np.array([1.0, 1.0])))
    replay.add(make_batch(np.arange(2, 3), rng), np.array([7.0]))
    replay.add(make_batch(np.arange(3, 4), rng))
    assert replay.priorities[3] == pytest.approx(stored_priorities(replay, np.array([7.0]))[0])


def _bad_batches() -> list[tuple[str, dict[str, np.ndarray], np.ndarray]]:
    rng = np.random.default_rng(0)
    good = make_batch(np.arange(4), rng)
    ok = np.ones(4)
    wrong_dtype = {**good, "obs": good["obs"].astype(np.float64)}
    wrong_shape = {**good, "obs": good["obs"][:, :, :2]}
    wrong_rows = {**good, "action": good["action"][:3]}
    missing = {key: value for key, value in good.items() if key != "terminal"}
    extra = {**good, "bonus": ok}
    not_array = {**good, "reward": [0.0, 1.0, 2.0, 3.0]}
    return [
        ("dtype", wrong_dtype, ok),
        ("shape", wrong_shape, ok),
        ("rows", wrong_rows, ok),
        ("missing", missing, ok),
        ("unexpected", extra, ok),
        ("ndarray", not_array, ok),
        ("finite", good, np.array([1.0, np.nan, 1.0, 1.0])),
        ("finite", good, np.array([1.0, np.inf, 1.0, 1.0])),
        ("shape", good, np.ones(3)),
    ]


@pytest.mark.parametrize("match, items, priorities", _bad_batches())
def test_bad_batches_are_refused_and_leave_the_buffer_unchanged(
    match: str, items: dict[str, np.ndarray], priorities: np.ndarray
) -> None:
    replay = make_replay(capacity=6)
    replay.add(make_batch(np.arange(4), np.random.default_rng(1)), np.arange(4.0))
    before = (replay.priorities.copy(), replay.generations.copy(), replay.cursor, len(replay), replay.inserted)
    with pytest.raises(ValueError, match=match):
        replay.add(items, priorities)
    after = (replay.priorities.copy(), replay.generations.copy(), replay.cursor, len(replay), replay.inserted)
    for b, a in zip(before, after, strict=True):
        np.testing.assert_array_equal(b, a)
    np.testing.assert_array_equal(slot_ids(replay)[:4], [0, 1, 2, 3])


# --- Priority updates ----------------------------------------------------------------------------------------


def test_priority_update_for_an_overwritten_slot_is_ignored() -> None:
    rng = np.random.default_rng(0)
    replay = make_replay(capacity=4)
    replay.add(make_batch(np.arange(4), rng), np.ones(4))
    sample = replay.sample(64)
    assert set(sample.indices) == {0, 1, 2, 3}
    replay.add(make_batch(np.arange(4, 6), rng), np.full(2, 2.0))  # overwrites slots 0 and 1
    overwritten = sample.indices < 2
    td = np.where(overwritten, 1e6, -100.0)
    applied = replay.update_priorities(sample.indices, sample.generations, td)
    assert applied == np.count_nonzero(~overwritten)
    assert replay.stale_updates == np.count_nonzero(overwritten)
    np.testing.assert_allclose(replay.priorities, stored_priorities(replay, np.array([2.0, 2.0, 100.0, 100.0])))
    assert replay.max_priority == 100.0


def test_non_finite_td_errors_are_ignored_and_counted() -> None:
    replay = make_replay(capacity=4)
    replay.add(make_batch(np.arange(3), np.random.default_rng(0)), np.ones(3))
    generations = replay.generations[:3].copy()
    applied = replay.update_priorities(np.arange(3), generations, np.array([np.nan, np.inf, 3.0]))
    assert applied == 1 and replay.nonfinite_updates == 2 and replay.stale_updates == 0
    np.testing.assert_allclose(replay.priorities[:3], stored_priorities(replay, np.array([1.0, 1.0, 3.0])))


def test_repeated_slot_in_one_update_takes_the_last_value() -> None:
    replay = make_replay(capacity=4)
    replay.add(make_batch(np.arange(2), np.random.default_rng(0)), np.ones(2))
    replay.update_priorities(np.array([1, 0, 1]), np.array([1, 1, 1]), np.array([5.0, 2.0, 9.0]))
    np.testing.assert_allclose(replay.priorities[:2], stored_priorities(replay, np.array([2.0, 9.0])))


@pytest.mark.parametrize(
    "indices, generations, td",
    [([0, 1], [1], [1.0, 1.0]), ([4], [1], [1.0]), ([-1], [1], [1.0]), ([0.0], [1], [1.0])],
)
def test_malformed_priority_updates_raise(indices: list, generations: list, td: list) -> None:
    replay = make_replay(capacity=4)
    replay.add(make_batch(np.arange(2), np.random.default_rng(0)))
    with pytest.raises(ValueError):
        replay.update_priorities(np.array(indices), np.array(generations), np.array(td))


# --- Save / load ---------------------------------------------------------------------------------------------


def used_replay(capacity: int, n_items: int, seed: int = 5) -> PrioritizedReplay:
    rng = np.random.default_rng(seed)
    replay = make_replay(seed=seed, capacity=capacity, beta_updates=100)
    replay.add(make_batch(np.arange(n_items), rng), rng.random(n_items) * 10)
    for _ in range(3):
        sample = replay.sample(8)
        replay.update_priorities(sample.indices, sample.generations, rng.standard_normal(8))
    return replay


@pytest.mark.parametrize("n_items", [0, 20, 45])  # empty, partly filled, wrapped
def test_save_load_round_trip_continues_identically(tmp_path: Path, n_items: int) -> None:
    replay = used_replay(32, n_items) if n_items else make_replay(capacity=32)
    path = tmp_path / "replay.npz"
    replay.save(path)
    loaded = PrioritizedReplay.load(path, replay.cfg, FIELDS)
    assert [p.name for p in tmp_path.iterdir()] == ["replay.npz"]  # no temp file left behind

    for attr in ("cursor", "max_priority", "inserted", "sampled", "sample_calls", "stale_updates", "beta"):
        assert getattr(loaded, attr) == getattr(replay, attr), attr
    assert len(loaded) == len(replay)
    np.testing.assert_array_equal(loaded.priorities, replay.priorities)
    np.testing.assert_array_equal(loaded.generations, replay.generations)
    rng = np.random.default_rng(9)
    more = make_batch(np.arange(100, 110), rng)
    np.testing.assert_array_equal(loaded.add(more, np.arange(10.0)), replay.add(more, np.arange(10.0)))
    expected, got = replay.sample(16), loaded.sample(16)
    np.testing.assert_array_equal(got.indices, expected.indices)
    np.testing.assert_array_equal(got.generations, expected.generations)
    np.testing.assert_array_equal(got.weights, expected.weights)
    for name in FIELDS:
        np.testing.assert_array_equal(got.items[name], expected.items[name])


def corruptions(good: bytes) -> dict[str, bytes]:
    middle = len(good) // 2
    flipped = bytearray(good)
    flipped[middle] ^= 0xFF
    return {
        "truncated": good[:middle],
        "flipped byte": bytes(flipped),
        "empty": b"",
        "garbage": np.random.default_rng(0).bytes(4096),
    }


@pytest.mark.parametrize("kind", ["truncated", "flipped byte", "empty", "garbage"])
def test_corrupt_files_are_refused(tmp_path: Path, kind: str) -> None:
    replay = used_replay(32, 45)
    path = tmp_path / "replay.npz"
    replay.save(path)
    path.write_bytes(corruptions(path.read_bytes())[kind])
    with pytest.raises(ReplayFileError):
        PrioritizedReplay.load(path, replay.cfg, FIELDS)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"capacity": 64}, "capacity"),
        ({"alpha": 0.7}, "alpha"),
        ({"priority_eps": 1e-2}, "priority_eps"),
    ],
)
def test_mismatched_config_is_refused(tmp_path: Path, change: dict, match: str) -> None:
    replay = used_replay(32, 10)
    replay.save(tmp_path / "replay.npz")
    with pytest.raises(ReplayFileError, match=match):
        PrioritizedReplay.load(tmp_path / "replay.npz", dataclasses.replace(replay.cfg, **change), FIELDS)


def test_mismatched_schema_and_foreign_npz_are_refused(tmp_path: Path) -> None:
    replay = used_replay(32, 10)
    replay.save(tmp_path / "replay.npz")
    with pytest.raises(ReplayFileError, match="schema"):
        PrioritizedReplay.load(tmp_path / "replay.npz", replay.cfg, transition_fields(k=1))
    np.savez(tmp_path / "other.npz", weights=np.zeros(3))
    with pytest.raises(ReplayFileError, match="meta"):
        PrioritizedReplay.load(tmp_path / "other.npz", replay.cfg, FIELDS)
    with open(tmp_path / "single.npz", "wb") as file:  # a bare .npy under an .npz name
        np.save(file, np.zeros(3))
    with pytest.raises(ReplayFileError, match="npy"):
        PrioritizedReplay.load(tmp_path / "single.npz", replay.cfg, FIELDS)
    with pytest.raises(FileNotFoundError):
        PrioritizedReplay.load(tmp_path / "missing.npz", replay.cfg, FIELDS)


def test_a_failed_save_keeps_the_previous_file(tmp_path: Path) -> None:
    path = tmp_path / "replay.npz"
    used_replay(32, 4).save(path)
    previous = path.read_bytes()
    # A real write failure: the child process may not write files over 64 KiB (EFBIG; Python ignores SIGXFSZ).
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(REPO)!r})
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_replay import used_replay
        try:
            used_replay(64, 64).save({str(path)!r})
        except OSError as exc:
            print("failed:", exc)
        """
    )
    limit = 64 * 1024

    def limit_file_size() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    done = subprocess.run(
        [sys.executable, "-c", script], preexec_fn=limit_file_size, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("failed:"), done.stdout
    assert path.read_bytes() == previous
    assert [p.name for p in tmp_path.iterdir()] == ["replay.npz"]
    assert len(PrioritizedReplay.load(path, make_replay(capacity=32).cfg, FIELDS)) == 4


# --- Samples-per-insert limiter ------------------------------------------------------------------------------


def test_limiter_waits_for_min_size_then_bounds_both_sides() -> None:
    limiter = SamplesPerInsertLimiter(ratio=4.0, min_size=10, tolerance=0.5)
    assert limiter.error_buffer == 20.0  # 0.5 * 4 * 10
    assert not limiter.can_sample(1)
    assert limiter.can_insert(10) and not limiter.can_insert(16)
    limiter.on_insert(9)
    assert not limiter.can_sample(1)
    limiter.on_insert(1)
    # Learning may now run up to error_buffer samples ahead of ratio * (inserts - min_size) ...
    assert limiter.can_sample(20) and not limiter.can_sample(21)
    # ... and acting up to error_buffer / ratio inserts ahead of it.
    assert limiter.can_insert(5) and not limiter.can_insert(6)
    limiter.on_sample(20)
    assert not limiter.can_sample(1)
    assert limiter.can_insert(10) and not limiter.can_insert(11)
    limiter.on_insert(10)
    assert limiter.samples_per_insert == pytest.approx(2.0)
    assert limiter.can_sample(40) and not limiter.can_sample(41)


def test_limiter_keeps_a_never_blocked_inbox_and_a_paused_learner_near_the_ratio() -> None:
    # The learner's pattern: every batch from Zenoh is inserted; an update runs only when can_sample allows.
    cfg = ReplayConfig(samples_per_insert=8.0, min_size=1000, spi_tolerance=0.5)
    limiter = SamplesPerInsertLimiter.from_config(cfg)
    rng = np.random.default_rng(0)
    batch = 64
    for _ in range(3000):
        limiter.on_insert(int(rng.integers(1, 40)))
        for _ in range(int(rng.integers(0, 12))):  # a learner of varying speed
            if limiter.can_sample(batch):
                limiter.on_sample(batch)
        target = cfg.samples_per_insert * max(0, limiter.inserts - cfg.min_size)
        assert limiter.samples <= target + limiter.error_buffer
    assert limiter.samples_per_insert == pytest.approx(8.0, rel=0.1)


def test_limiter_buffer_always_lets_one_insert_buy_ratio_samples() -> None:
    limiter = SamplesPerInsertLimiter(ratio=8.0, min_size=0, tolerance=0.0)
    assert limiter.error_buffer == 8.0
    for _ in range(10):
        assert limiter.can_insert(1)
        limiter.on_insert(1)
        assert limiter.can_sample(8) and not limiter.can_sample(17)
        limiter.on_sample(8)


@pytest.mark.parametrize(
    "ratio, min_size, tolerance", [(0.0, 10, 0.5), (np.inf, 10, 0.5), (1.0, -1, 0.5), (1.0, 10, -0.1)]
)
def test_limiter_rejects_bad_settings(ratio: float, min_size: int, tolerance: float) -> None:
    with pytest.raises(ValueError):
        SamplesPerInsertLimiter(ratio, min_size, tolerance)
