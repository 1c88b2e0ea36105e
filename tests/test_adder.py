"""The adder's n-step SMDP spans: returns, discounts, bootstrap observations and episode ends."""

import numpy as np
import pytest

from actors.adder import SMDPAdder

K, C, F = 3, 4, 5


def observation(t: int) -> dict[str, np.ndarray]:
    """An observation tagged with its decision index t (every feature equals t)."""
    return {
        "obs": np.full((K, C, F), float(t), dtype=np.float32),
        "obs_mask": np.ones((K, C), dtype=np.uint8),
        "pad_mask": np.zeros(K, dtype=np.uint8),
    }


def run_episode(adder: SMDPAdder, rewards, discounts, *, truncated: bool = False) -> None:
    for t, (r, d) in enumerate(zip(rewards, discounts, strict=True)):
        last = t == len(rewards) - 1
        adder.add(observation(t), t % C, r, d, observation(t + 1), last and not truncated, last and truncated)


def expected_span(rewards, discounts, start: int, n: int) -> tuple[float, float, int]:
    stop = min(start + n, len(rewards))
    ret, disc = 0.0, 1.0
    for j in range(start, stop):
        ret += disc * rewards[j]
        disc *= discounts[j]
    return ret, disc, stop


@pytest.mark.parametrize("n_step", [1, 2, 3, 7])
@pytest.mark.parametrize("truncated", [False, True])
def test_spans_cover_every_decision_with_the_right_return(n_step, truncated):
    rng = np.random.default_rng(n_step)
    rewards = rng.normal(size=6).tolist()
    discounts = rng.uniform(0.8, 0.99, size=6).tolist()
    adder = SMDPAdder(batch_size=1, n_step=n_step)
    run_episode(adder, rewards, discounts, truncated=truncated)
    batch = adder.pop(None)
    assert len(batch["action"]) == 6  # one transition per decision, none lost at the episode's end
    order = np.argsort(batch["obs"][:, 0, 0, 0])
    for row, start in zip(order, range(6), strict=True):
        ret, disc, stop = expected_span(rewards, discounts, start, n_step)
        assert batch["obs"][row, 0, 0, 0] == start
        assert batch["action"][row] == start % C
        assert batch["reward"][row] == pytest.approx(ret, rel=1e-5)
        assert batch["discount"][row] == pytest.approx(disc, rel=1e-5)
        assert batch["next_obs"][row, 0, 0, 0] == stop  # bootstrap from the span's last next observation
        ends = stop == 6
        assert batch["terminal"][row] == (ends and not truncated)
        assert batch["truncated"][row] == (ends and truncated)


def test_one_step_is_emitted_at_once_and_longer_spans_wait():
    one, three = SMDPAdder(batch_size=1, n_step=1), SMDPAdder(batch_size=1, n_step=3)
    for t in range(2):
        one.add(observation(t), 0, 1.0, 0.9, observation(t + 1), False, False)
        three.add(observation(t), 0, 1.0, 0.9, observation(t + 1), False, False)
    assert len(one) == 2 and len(three) == 0
    three.add(observation(2), 0, 1.0, 0.9, observation(3), False, False)
    assert len(three) == 1


def test_an_invalid_span_is_refused():
    with pytest.raises(ValueError, match="n_step"):
        SMDPAdder(batch_size=4, n_step=0)
