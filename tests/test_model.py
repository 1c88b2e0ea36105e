"""The DTQN (common/model.py): shapes, masking, causality, normalization, action selection, descriptions."""

from __future__ import annotations

import io

import msgpack
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from common.config import ModelConfig
from common.features import VIA_SEEN, VIA_TIME, route_cost
from common.model import (
    DEFAULT_FEATURE_OFFSETS,
    DEFAULT_FEATURE_SCALES,
    DTQN,
    FEATURE_NAMES,
    masked_argmax,
    model_from_dict,
    model_to_dict,
    select_subgoal,
)

PAPER16 = {"features": "paper", "n_features": 16}
"""The paper's 16-D schema: these tests feed hand-made 16-feature batches."""

C = 9
F = 16


def make_obs(rng: np.random.Generator, b: int, k: int, shared: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Raw features in realistic ranges and a front-padded pad mask.

    shared=True is history_mode "chosen" (the k-1 history positions are the same for every candidate);
    shared=False gives every candidate its own history, as "tile" does. Padded positions are zeros.
    """
    lo = np.array([-5, -5, -1, -1, -20, -20, 0, -5, -5, -20, -20, 0, 0, 0, 0, 0], dtype=np.float32)
    hi = np.array([15, 15, 1, 1, 20, 20, 28, 15, 15, 20, 20, 28, 10, 28, 10, 1], dtype=np.float32)
    obs = rng.uniform(lo, hi, size=(b, C, k, F)).astype(np.float32)
    if shared and k > 1:
        obs[:, :, :-1] = obs[:, :1, :-1]
    n_real = rng.integers(1, k + 1, size=b)  # 1 = only the candidate itself is real
    pad = np.arange(k)[None, :] >= (k - n_real)[:, None]
    obs *= pad[:, None, :, None]
    return torch.from_numpy(obs), torch.from_numpy(pad)



@pytest.fixture
def net() -> DTQN:
    torch.manual_seed(0)
    return DTQN(ModelConfig(**PAPER16)).eval()


def test_feature_schema_matches_spec() -> None:
    assert FEATURE_NAMES == (
        "x", "y", "vx", "vy", "gx-x", "gy-y", "d_goal", "cx", "cy", "cx-x", "cy-y", "d_cand",
        "n_enemy", "d_min_enemy", "n_vis", "seen",
    )  # fmt: skip
    assert len(DEFAULT_FEATURE_OFFSETS) == len(DEFAULT_FEATURE_SCALES) == ModelConfig(**PAPER16).n_features
    # Corner positions of the [-5, 15]^2 workspace land at -1 and 1.
    x = FEATURE_NAMES.index("x")
    assert (-5 - DEFAULT_FEATURE_OFFSETS[x]) / DEFAULT_FEATURE_SCALES[x] == -1.0
    assert (15 - DEFAULT_FEATURE_OFFSETS[x]) / DEFAULT_FEATURE_SCALES[x] == 1.0


@pytest.mark.parametrize("shared", [True, False])
def test_output_shapes_and_finite(net: DTQN, shared: bool) -> None:
    obs, pad = make_obs(np.random.default_rng(1), 6, 3, shared)
    pad[0] = torch.tensor([False, False, True])  # everything but the candidate is padding
    with torch.no_grad():
        q, per_position = net(obs, pad), net.q_per_position(obs, pad)
    assert q.shape == (6, C) and q.dtype == torch.float32
    assert per_position.shape == (6, C, 3)
    assert torch.isfinite(q).all() and torch.isfinite(per_position).all()
    torch.testing.assert_close(per_position[..., -1], q, atol=1e-5, rtol=1e-5)


def test_bad_shapes_raise(net: DTQN) -> None:
    obs, pad = make_obs(np.random.default_rng(2), 2, 3)
    with pytest.raises(ValueError, match="B, C, k, F"):
        net(obs[0], pad)
    with pytest.raises(ValueError, match="k=2"):
        net(obs[:, :, 1:], pad[:, 1:])
    with pytest.raises(ValueError, match="pad_mask"):
        net(obs, pad[:1])


def test_shared_prefix_packing_equals_per_candidate_sequences(net: DTQN) -> None:
    """The packed path (one sequence of k-1+C tokens) computes what C separate sequences compute."""
    obs, pad = make_obs(np.random.default_rng(3), 5, 3, shared=True)
    with torch.no_grad():
        packed = net.q_per_position(obs, pad)
        separate = torch.cat([net.q_per_position(obs[:, i : i + 1], pad) for i in range(C)], dim=1)
    real = pad[:, None, :].expand_as(packed)
    torch.testing.assert_close(packed[real], separate[real], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("shared", [True, False])
def test_padding_does_not_change_q(net: DTQN, shared: bool) -> None:
    rng = np.random.default_rng(4)
    obs, pad = make_obs(rng, 8, 3, shared)
    pad[:3] = torch.tensor([False, True, True])
    pad[3:6] = torch.tensor([False, False, True])
    assert (~pad).any()
    noisy = obs.clone()
    garbage = torch.from_numpy(rng.normal(0, 50, size=noisy.shape).astype(np.float32))
    if shared:  # the same garbage for every candidate keeps the packed path
        garbage[:] = garbage[:, :1]
    padded = ~pad[:, None, :, None].expand_as(noisy)
    noisy[padded] = garbage[padded]
    with torch.no_grad():
        q, q_noisy = net(obs, pad), net(noisy, pad)
    assert not torch.equal(obs, noisy)
    torch.testing.assert_close(q_noisy, q, atol=1e-5, rtol=1e-5)
    # ... while the same change at real positions does change Q.
    with torch.no_grad():
        q_real = net(obs + 1.0, pad)
    assert (q_real - q).abs().max() > 1e-3


@pytest.mark.parametrize("shared", [True, False])
def test_causality(net: DTQN, shared: bool) -> None:
    obs, pad = make_obs(np.random.default_rng(5), 4, 3, shared)
    pad[:] = True
    with torch.no_grad():
        base = net.q_per_position(obs, pad)
        # The last position of candidate 2: only candidate 2's Q moves.
        changed = obs.clone()
        changed[:, 2, -1, :] += 3.0
        out = net.q_per_position(changed, pad)
        assert (out[:, 2, -1] - base[:, 2, -1]).abs().min() > 1e-4
        others = [i for i in range(C) if i != 2]
        torch.testing.assert_close(out[:, others], base[:, others], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out[:, 2, :-1], base[:, 2, :-1], atol=1e-5, rtol=1e-5)
        # A middle history position (shared by all candidates): later positions move, earlier ones do not.
        changed = obs.clone()
        changed[:, :, 1, :] += 3.0
        out = net.q_per_position(changed, pad)
        torch.testing.assert_close(out[..., 0], base[..., 0], atol=1e-5, rtol=1e-5)
        assert (out[..., 1:] - base[..., 1:]).abs().amin(dim=(0, 1)).min() > 1e-4


def test_memoryless_k1() -> None:
    torch.manual_seed(0)
    net = DTQN(ModelConfig(**PAPER16, history=1))
    obs, pad = make_obs(np.random.default_rng(6), 4, 1)
    assert pad.all()
    q = net(obs, pad)
    assert q.shape == (4, C) and torch.isfinite(q).all()
    q.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
    assert net.q_per_position(obs, pad).shape == (4, C, 1)


def test_feature_scales_live_in_the_state_dict() -> None:
    offsets = tuple(float(i) for i in range(F))
    scales = tuple(float(i + 2) for i in range(F))
    torch.manual_seed(0)
    source = DTQN(ModelConfig(**PAPER16), feature_offsets=offsets, feature_scales=scales).eval()
    buffer = io.BytesIO()
    torch.save(source.state_dict(), buffer)
    state = torch.load(io.BytesIO(buffer.getvalue()), weights_only=True)
    assert state["feature_scale"].tolist() == list(scales)
    assert state["feature_offset"].tolist() == list(offsets)
    receiver = DTQN(ModelConfig(**PAPER16)).eval()  # built with the defaults, like an actor would be
    receiver.load_state_dict(state)
    assert receiver.feature_scale.tolist() == list(scales)
    obs, pad = make_obs(np.random.default_rng(7), 3, 3)
    with torch.no_grad():
        torch.testing.assert_close(receiver(obs, pad), source(obs, pad))


def test_normalization_is_applied() -> None:
    """Doubling offsets, scales and inputs together leaves Q unchanged; doubling only the inputs does not."""
    torch.manual_seed(0)
    net = DTQN(ModelConfig(**PAPER16)).eval()
    doubled = DTQN(
        ModelConfig(**PAPER16),
        feature_offsets=tuple(2 * o for o in DEFAULT_FEATURE_OFFSETS),
        feature_scales=tuple(2 * s for s in DEFAULT_FEATURE_SCALES),
    ).eval()
    state = {k: v for k, v in net.state_dict().items() if k not in ("feature_offset", "feature_scale")}
    doubled.load_state_dict(state, strict=False)
    obs, pad = make_obs(np.random.default_rng(8), 3, 3)
    with torch.no_grad():
        torch.testing.assert_close(doubled(2 * obs, pad), net(obs, pad), atol=1e-5, rtol=1e-5)
        assert (net(2 * obs, pad) - net(obs, pad)).abs().max() > 1e-3


def test_bad_feature_scales_raise() -> None:
    with pytest.raises(ValueError, match="positive"):
        DTQN(ModelConfig(**PAPER16), feature_scales=(0.0,) * F)
    with pytest.raises(ValueError, match="16 entries"):
        DTQN(ModelConfig(**PAPER16), feature_offsets=(0.0,) * 3)


@settings(max_examples=200, deadline=None)
@given(
    q=st.lists(st.floats(-1e6, 1e6), min_size=C, max_size=C),
    mask=st.lists(st.booleans(), min_size=C, max_size=C).filter(any),
)
def test_masked_argmax_never_picks_a_masked_candidate(q: list[float], mask: list[bool]) -> None:
    qt, mt = torch.tensor([q], dtype=torch.float64), torch.tensor([mask])
    best = int(masked_argmax(qt, mt)[0])
    assert mask[best]
    assert q[best] == max(v for v, m in zip(q, mask, strict=True) if m)


def test_masked_argmax_batch_and_errors() -> None:
    q = torch.tensor([[5.0, 1.0, 2.0], [0.0, 9.0, 3.0]])
    mask = torch.tensor([[0, 1, 1], [1, 0, 1]], dtype=torch.uint8)
    assert masked_argmax(q, mask).tolist() == [2, 2]
    assert masked_argmax(q.numpy(), mask.numpy()).dtype == torch.int64
    with pytest.raises(ValueError, match="no valid candidate"):
        masked_argmax(q, torch.tensor([[0, 0, 0], [1, 1, 1]]))
    with pytest.raises(ValueError, match="same shape"):
        masked_argmax(q, mask[:1])


@pytest.mark.parametrize(
    ("gap", "keeps"),
    [(0.10, True), (0.149, True), (0.15, True), (0.151, False), (0.30, False)],
)
def test_hysteresis_switches_exactly_beyond_the_bonus(gap: float, keeps: bool) -> None:
    # The previous subgoal (2) trails candidate 0 by `gap`; an exact tie after the bonus keeps it.
    q = np.array([1.0 + gap, 0.0, 1.0, 7.0])
    mask = np.array([1, 1, 1, 0], dtype=np.uint8)
    assert select_subgoal(q, mask, prev=2) == (2 if keeps else 0)
    assert select_subgoal(q, mask, prev=None) == 0  # no bonus: the plain masked argmax
    assert select_subgoal(q, mask, prev=2, hysteresis=0.0) == 0


def test_hysteresis_ignores_a_previous_subgoal_that_is_no_longer_valid() -> None:
    q = np.array([0.0, 5.0, 4.95])
    assert select_subgoal(q, np.array([1, 1, 1]), prev=2) == 2
    assert select_subgoal(q, np.array([1, 1, 0]), prev=2) == 1
    # The bonus never makes a masked candidate win.
    assert select_subgoal(np.array([9.0, 1.0]), np.array([0, 1]), prev=0) == 1


def test_select_subgoal_errors() -> None:
    with pytest.raises(ValueError, match="no valid candidate"):
        select_subgoal(np.zeros(3), np.zeros(3), prev=None)
    with pytest.raises(ValueError, match="non-finite"):
        select_subgoal(np.array([np.nan, 1.0]), np.array([1, 1]), prev=None)
    with pytest.raises(ValueError, match="not a candidate index"):
        select_subgoal(np.zeros(3), np.ones(3), prev=3)
    with pytest.raises(ValueError, match=r"\(C,\)"):
        select_subgoal(np.zeros((2, 3)), np.ones((2, 3)), prev=None)
    # A NaN on a masked candidate is irrelevant.
    assert select_subgoal(np.array([np.nan, 1.0]), np.array([0, 1]), prev=None) == 1


def test_model_description_round_trips_through_msgpack() -> None:
    cfg = ModelConfig(**PAPER16, history=1, n_layers=3, dropout=0.1)
    wire = msgpack.unpackb(msgpack.packb(model_to_dict(cfg)))
    assert model_from_dict(wire) == cfg
    assert model_from_dict(wire, expect=cfg) == cfg
    rebuilt = DTQN(model_from_dict(wire))
    rebuilt.load_state_dict(DTQN(cfg).state_dict())  # same layout: loads strictly


def test_model_description_mismatches_are_clear() -> None:
    good = model_to_dict(ModelConfig(**PAPER16))
    with pytest.raises(ValueError, match="history: received 1, expected 3"):
        model_from_dict(model_to_dict(ModelConfig(**PAPER16, history=1)), expect=ModelConfig(**PAPER16))
    with pytest.raises(ValueError, match="architecture"):
        model_from_dict({**good, "arch": "lstm"})
    with pytest.raises(ValueError, match=r"missing fields \['d_model'\]"):
        model_from_dict({k: v for k, v in good.items() if k != "d_model"})
    with pytest.raises(ValueError, match=r"unknown fields \['width'\]"):
        model_from_dict({**good, "width": 3})
    with pytest.raises(ValueError, match="n_heads = '4' is not a int"):
        model_from_dict({**good, "n_heads": "4"})
    with pytest.raises(ValueError, match="divisible"):
        model_from_dict({**good, "n_heads": 5})
    with pytest.raises(ValueError, match="must be a map"):
        model_from_dict([1, 2])  # type: ignore[arg-type]
    assert model_from_dict({**good, "dropout": 0}).dropout == 0.0


def _route_obs(rng: np.random.Generator, b: int) -> tuple[torch.Tensor, torch.Tensor]:
    obs = rng.uniform(-2, 2, size=(b, C, 3, 23)).astype(np.float32)
    obs[:, :, :-1] = obs[:, :1, :-1]
    obs[..., VIA_SEEN] = rng.uniform(0, 15, size=(b, C, 3))
    obs[..., VIA_TIME] = rng.uniform(0, 30, size=(b, C, 3))
    return torch.from_numpy(obs), torch.ones(b, 3, dtype=torch.bool)


def test_route_advice_starts_as_the_route_rule_and_learns_a_correction() -> None:
    torch.manual_seed(0)
    net = DTQN(ModelConfig(features="imagined", n_features=23, route_advice=8.0))
    obs, pad = _route_obs(np.random.default_rng(0), 32)
    mask = torch.from_numpy(np.random.default_rng(1).random((32, C)) < 0.7)
    mask[:, -1] = True
    q = net(obs, pad)
    assert torch.equal(q, -8.0 * route_cost(obs[:, :, -1]))
    cost = torch.where(mask, route_cost(obs[:, :, -1]), torch.inf)
    assert torch.equal(masked_argmax(q, mask), cost.argmin(dim=1))
    assert torch.equal(net.q_per_position(obs, pad)[..., -1], q)
    # The same inputs without the shared prefix take the unpacked path: the advice is the same.
    unshared = obs.clone()
    unshared[:, 1:, :-1] += 0.5
    assert torch.allclose(net(unshared, pad), -8.0 * route_cost(unshared[:, :, -1]))

    # The DTQN's part is trainable: a target 1 above the advice is learned, the advice itself is not a parameter.
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(200):
        opt.zero_grad()
        loss = (net(obs, pad) - (q.detach() + 1.0)).pow(2).mean()
        loss.backward()
        opt.step()
    assert loss.item() < 1e-2


@pytest.mark.parametrize(
    "fields, message",
    [
        ({**PAPER16, "route_advice": 8.0}, "route schema"),
        ({"arch": "lstm", "route_advice": 8.0}, "route schema"),
        ({"route_advice": float("nan")}, "finite"),
        ({"route_advice": float("inf")}, "finite"),
        ({"route_advice": -1.0}, "finite"),
    ],
)
def test_route_advice_needs_a_route_schema_and_a_finite_weight(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        model_to_dict(ModelConfig(**fields))


def test_a_description_from_before_route_advice_reads_as_advice_off() -> None:
    old = {k: v for k, v in model_to_dict(ModelConfig()).items() if k != "route_advice"}
    assert model_from_dict(old) == ModelConfig()
    advised = ModelConfig(route_advice=8.0)
    assert model_from_dict(msgpack.unpackb(msgpack.packb(model_to_dict(advised))), expect=advised) == advised
    with pytest.raises(ValueError, match="route_advice: received 0.0, expected 8.0"):
        model_from_dict(old, expect=advised)


@pytest.mark.parametrize("history_visible", [True, False])
def test_network_fits_a_toy_q_function_that_needs_memory(history_visible: bool) -> None:
    """Q = -0.1 d_cand now + 2 if the agent was seen one decision ago.

    The second term lives only in the history: the net fits Q when it sees the history and cannot when the
    history is marked as padding, which shows the memory is what carries it.
    """
    torch.manual_seed(0)
    rng = np.random.default_rng(10)
    cfg = ModelConfig(**PAPER16)
    net = DTQN(cfg)
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3)
    d_cand, seen = FEATURE_NAMES.index("d_cand"), FEATURE_NAMES.index("seen")

    def sample(b: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        obs, pad = make_obs(rng, b, cfg.history)
        pad[:] = True
        pad[:, :-1] = history_visible
        obs[:, :, :, seen] = torch.from_numpy(rng.integers(0, 2, size=(b, 1, cfg.history)).astype(np.float32))
        target = -0.1 * obs[:, :, -1, d_cand] + 2.0 * obs[:, :, -2, seen]
        return obs, pad, target

    for _ in range(200):
        obs, pad, target = sample(16)
        loss = torch.nn.functional.mse_loss(net(obs, pad), target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    obs, pad, target = sample(256)
    with torch.no_grad():
        unexplained = float((net(obs, pad) - target).square().mean() / target.var())
    if history_visible:
        assert unexplained < 0.05
    else:
        assert unexplained > 0.3
