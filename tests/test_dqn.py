"""The Double-DQN update (learner/dqn.py) against a per-sample reference, plus targets, losses and state."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from common.config import DQNConfig, ModelConfig
from common.model import DTQN, double_dqn_target, td_error_for_priorities
from learner.dqn import DoubleDQN
from tests.test_model import PAPER16, make_obs

C = 9


def make_batch(rng: np.random.Generator, b: int, k: int = 3) -> dict[str, np.ndarray]:
    """A wire-layout batch with masked candidates, front padding, terminals and truncations."""
    obs, pad = make_obs(rng, b, k)
    next_obs, next_pad = make_obs(rng, b, k)
    obs_mask = rng.random((b, C)) < 0.5
    obs_mask[:, -1] = True  # the goal is always a candidate
    next_mask = rng.random((b, C)) < 0.5
    next_mask[:, -1] = True
    terminal = rng.random(b) < 0.25
    truncated = ~terminal & (rng.random(b) < 0.3)
    return {
        "obs": obs.numpy(), "obs_mask": obs_mask.astype(np.uint8), "pad_mask": pad.numpy().astype(np.uint8),
        "action": np.array([rng.choice(np.flatnonzero(m)) for m in obs_mask], dtype=np.int64),
        "reward": rng.normal(0, 3, size=b).astype(np.float32),
        "discount": (0.99 ** rng.integers(1, 21, size=b)).astype(np.float32),
        "next_obs": next_obs.numpy(), "next_obs_mask": next_mask.astype(np.uint8),
        "next_pad_mask": next_pad.numpy().astype(np.uint8),
        "terminal": terminal.astype(np.uint8), "truncated": truncated.astype(np.uint8),
        "priority": np.ones(b, dtype=np.float32),
    }  # fmt: skip


def make_learner(seed: int = 0, **cfg: object) -> DoubleDQN:
    torch.manual_seed(seed)
    learner = DoubleDQN(DTQN(ModelConfig(**PAPER16)), DQNConfig(**cfg))  # type: ignore[arg-type]
    # A target that differs from the online net, so online-selects / target-evaluates is actually tested.
    with torch.no_grad():
        for p in learner.target.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return learner


def reference_td(learner: DoubleDQN, batch: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(y - Q(h, a), Q(h, a)), one transition and one candidate at a time, from the SPEC's formula."""

    def q_values(net: DTQN, obs: np.ndarray, pad: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.from_numpy(obs[None]), torch.from_numpy(pad[None])).numpy()[0]

    td, q_taken = [], []
    for i in range(len(batch["action"])):
        q = q_values(learner.online, batch["obs"][i], batch["pad_mask"][i])[batch["action"][i]]
        online_next = q_values(learner.online, batch["next_obs"][i], batch["next_pad_mask"][i])
        target_next = q_values(learner.target, batch["next_obs"][i], batch["next_pad_mask"][i])
        best, best_q = None, -np.inf
        for j in range(C):
            if batch["next_obs_mask"][i, j] and online_next[j] > best_q:
                best, best_q = j, online_next[j]
        # Truncation does not stop the bootstrap; only a terminal (or nothing to choose from) does.
        bootstrap = 0.0 if batch["terminal"][i] or best is None else target_next[best]
        td.append(batch["reward"][i] + batch["discount"][i] * bootstrap - q)
        q_taken.append(q)
    return np.array(td), np.array(q_taken)


def test_double_dqn_target_on_hand_made_values() -> None:
    # Row 0: the online net prefers candidate 2, the target prefers 0: Double DQN evaluates 2 with the target.
    # Row 1: the online net's favourite (0) is masked, so candidate 1 is chosen.
    # Row 2: terminal: no bootstrap. Row 3: truncated (not terminal): bootstraps as usual.
    # Row 4: no valid next candidate and not terminal: bootstrap 0, no NaN.
    online = torch.tensor([[1.0, 2.0, 3.0], [9.0, 5.0, 1.0], [1.0, 2.0, 3.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    target = torch.tensor([[30.0, 20.0, 10.0], [7.0, 4.0, 8.0], [5.0, 5.0, 5.0], [2.0, 6.0, 3.0], [4.0, 4.0, 4.0]])
    mask = torch.tensor([[1, 1, 1], [0, 1, 1], [1, 1, 1], [1, 1, 1], [0, 0, 0]], dtype=torch.uint8)
    reward = torch.tensor([1.0, 1.0, 1.0, 1.0, 1.0])
    discount = torch.tensor([0.5, 0.5, 0.5, 0.5, 0.5])
    terminal = torch.tensor([0, 0, 1, 0, 0], dtype=torch.uint8)
    y = double_dqn_target(online, target, mask, reward, discount, terminal)
    assert y.tolist() == [1.0 + 0.5 * 10.0, 1.0 + 0.5 * 4.0, 1.0, 1.0 + 0.5 * 6.0, 1.0]


def test_update_td_errors_and_loss_match_the_reference_loop() -> None:
    batch = make_batch(np.random.default_rng(0), 24)
    assert batch["terminal"].any() and batch["truncated"].any() and not batch["pad_mask"].all()
    weights = np.random.default_rng(1).uniform(0.2, 1.0, size=24).astype(np.float32)
    learner = make_learner()
    expected, q = reference_td(learner, batch)
    result = learner.update(batch, weights)
    np.testing.assert_allclose(result.td_errors, np.abs(expected), rtol=1e-4, atol=1e-4)
    assert result.td_errors.dtype == np.float32
    assert result.loss == pytest.approx(float(np.mean(weights * 0.5 * expected**2)), rel=1e-4)
    assert result.mean_q == pytest.approx(float(q.mean()), rel=1e-4, abs=1e-5)
    assert np.isfinite(result.grad_norm) and result.grad_norm > 0


def test_priorities_from_an_actor_match_the_learner() -> None:
    batch = make_batch(np.random.default_rng(2), 16)
    learner = make_learner()
    from_actor = td_error_for_priorities(learner.online, batch, target=learner.target)
    result = learner.update(batch, np.ones(16, dtype=np.float32))
    np.testing.assert_allclose(from_actor, result.td_errors, rtol=1e-5, atol=1e-5)


def test_priorities_without_a_target_use_the_online_net_for_both() -> None:
    batch = make_batch(np.random.default_rng(13), 12)
    torch.manual_seed(0)
    learner = DoubleDQN(DTQN(ModelConfig(**PAPER16)))  # target == online, as an actor's single copy
    expected, _ = reference_td(learner, batch)
    learner.online.train()
    got = td_error_for_priorities(learner.online, batch)
    assert got.dtype == np.float32 and got.shape == (12,)
    np.testing.assert_allclose(got, np.abs(expected), rtol=1e-4, atol=1e-4)
    assert learner.online.training  # the caller's mode is restored


def test_non_terminal_next_state_without_candidates_bootstraps_zero() -> None:
    batch = make_batch(np.random.default_rng(3), 8)
    batch["next_obs_mask"][0] = 0
    batch["terminal"][0] = 0
    learner = make_learner()
    expected, _ = reference_td(learner, batch)
    result = learner.update(batch, np.ones(8, dtype=np.float32))
    assert np.isfinite(result.td_errors).all() and np.isfinite(result.loss)
    np.testing.assert_allclose(result.td_errors, np.abs(expected), rtol=1e-4, atol=1e-4)


def test_huber_loss_and_importance_weights() -> None:
    batch = make_batch(np.random.default_rng(4), 16)
    batch["reward"] *= 10  # push some errors past delta
    weights = np.linspace(0.1, 1.0, 16, dtype=np.float32)
    learner = make_learner(loss="huber", huber_delta=10.0)
    td, _ = reference_td(learner, batch)
    assert (np.abs(td) > 10.0).any() and (np.abs(td) < 10.0).any()
    huber = np.where(np.abs(td) <= 10.0, 0.5 * td**2, 10.0 * (np.abs(td) - 5.0))
    result = learner.update(batch, weights)
    assert result.loss == pytest.approx(float(np.mean(weights * huber)), rel=1e-4)


def test_zero_weights_give_no_gradient() -> None:
    batch = make_batch(np.random.default_rng(5), 8)
    learner = make_learner()
    before = [p.detach().clone() for p in learner.online.parameters()]
    result = learner.update(batch, np.zeros(8, dtype=np.float32))
    assert result.loss == 0.0 and result.grad_norm == 0.0
    assert all(torch.equal(a, b) for a, b in zip(before, learner.online.parameters(), strict=True))


def test_a_non_finite_gradient_skips_the_step() -> None:
    batch = make_batch(np.random.default_rng(11), 8)
    batch["reward"][:] = 3e38  # finite, but its square overflows
    learner = make_learner()
    before = [p.detach().clone() for p in learner.online.parameters()]
    result = learner.update(batch, np.ones(8, dtype=np.float32))
    assert not np.isfinite(result.grad_norm)
    assert learner.skipped_steps == 1 and learner.updates == 0
    assert all(torch.equal(a, b) for a, b in zip(before, learner.online.parameters(), strict=True))
    # The next sane batch trains as usual.
    learner.update(make_batch(np.random.default_rng(12), 8), np.ones(8, dtype=np.float32))
    assert learner.updates == 1 and all(torch.isfinite(p).all() for p in learner.online.parameters())


def test_updates_reduce_the_loss_on_a_fixed_batch() -> None:
    batch = make_batch(np.random.default_rng(6), 64)
    weights = np.ones(64, dtype=np.float32)
    learner = make_learner(target_period=10_000)
    losses = [learner.update(batch, weights).loss for _ in range(60)]
    assert losses[-1] < 0.3 * losses[0], losses[::10]


def test_hard_target_update_copies_every_period() -> None:
    batch = make_batch(np.random.default_rng(7), 8)
    learner = make_learner(target_update="hard", target_period=3)
    initial = [p.clone() for p in learner.target.parameters()]
    for _ in range(2):
        learner.update(batch, np.ones(8, dtype=np.float32))
        assert all(torch.equal(a, b) for a, b in zip(initial, learner.target.parameters(), strict=True))
    learner.update(batch, np.ones(8, dtype=np.float32))
    assert learner.updates == 3
    for online, target in zip(learner.online.parameters(), learner.target.parameters(), strict=True):
        assert torch.equal(online, target)
        assert not target.requires_grad


def test_polyak_target_update_averages_every_step() -> None:
    batch = make_batch(np.random.default_rng(8), 8)
    learner = make_learner(target_update="polyak", polyak_tau=0.1)
    old_target = [p.clone() for p in learner.target.parameters()]
    learner.update(batch, np.ones(8, dtype=np.float32))
    for old, online, target in zip(old_target, learner.online.parameters(), learner.target.parameters(), strict=True):
        torch.testing.assert_close(target, 0.9 * old + 0.1 * online.detach())


def test_state_dict_round_trip_resumes_identically() -> None:
    batch = make_batch(np.random.default_rng(9), 16)
    weights = np.ones(16, dtype=np.float32)
    first = make_learner(seed=1, target_update="hard", target_period=4)
    for _ in range(3):
        first.update(batch, weights)
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)
    second = make_learner(seed=2, target_update="hard", target_period=4)
    second.load_state_dict(torch.load(io.BytesIO(buffer.getvalue()), weights_only=True))
    assert second.updates == 3
    for _ in range(2):  # the 4th update also performs the hard copy in both
        a, b = first.update(batch, weights), second.update(batch, weights)
        np.testing.assert_array_equal(a.td_errors, b.td_errors)
        assert a.loss == b.loss
    for net in ("online", "target"):
        for p, q in zip(getattr(first, net).parameters(), getattr(second, net).parameters(), strict=True):
            assert torch.equal(p, q)


def test_state_dict_of_another_model_is_rejected() -> None:
    state = DoubleDQN(DTQN(ModelConfig(**PAPER16, history=1))).state_dict()
    with pytest.raises(ValueError, match="history: received 1, expected 3"):
        make_learner().load_state_dict(state)


def test_bad_batches_and_weights_raise() -> None:
    learner = make_learner()
    batch = make_batch(np.random.default_rng(10), 4)
    ones = np.ones(4, dtype=np.float32)
    with pytest.raises(ValueError, match="empty"):
        learner.update({key: value[:0] for key, value in batch.items()}, ones[:0])
    with pytest.raises(ValueError, match="lacks"):
        learner.update({k: v for k, v in batch.items() if k != "next_obs_mask"}, ones)
    with pytest.raises(ValueError, match="action outside"):
        learner.update({**batch, "action": np.array([0, 1, 2, C])}, ones)
    with pytest.raises(ValueError, match="next_obs holds NaN"):
        learner.update({**batch, "next_obs": np.full_like(batch["next_obs"], np.nan)}, ones)
    with pytest.raises(ValueError, match="reward has shape"):
        learner.update({**batch, "reward": batch["reward"][:3]}, ones)
    short = {key: batch[key][:, :, 1:] for key in ("obs", "next_obs")}
    short.update({key: batch[key][:, 1:] for key in ("pad_mask", "next_pad_mask")})
    with pytest.raises(ValueError, match="k=2"):
        learner.update({**batch, **short}, ones)
    for bad in (np.ones(3, dtype=np.float32), -ones, np.full(4, np.nan, dtype=np.float32)):
        with pytest.raises(ValueError, match="weights"):
            learner.update(batch, bad)
    assert learner.updates == 0


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ({"loss": "l1"}, "loss"),
        ({"target_update": "soft"}, "target_update"),
        ({"target_update": "hard", "target_period": 0}, "target_period"),
        ({"target_update": "polyak", "polyak_tau": 0.0}, "polyak_tau"),
        ({"lr": 0.0}, "lr"),
    ],
)
def test_bad_config_raises(bad: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_learner(**bad)
