"""`python -m learner.cql`: the EnCoMP baseline, offline Conservative Q-Learning from a HAVEN run's MCAP log.

EnCoMP (Hossain et al. 2024) learns covert navigation offline with CQL from a cover map and a threat map.
Here its data are the transitions a HAVEN training run logged (learner/log/), each mapped to
(state, heading action, reward, next state):

- state: the current candidates' features at the last history position, the (C, 16) block plus its validity
  mask (cover: obstacle candidates' relative positions and n_vis; threat: d_min_enemy, n_enemy, seen),
- action: the heading bin (8 bins of 45 deg, common.lstm_model.heading_bin) of the chosen subgoal's direction
  (cx - x, cy - y) from the agent,
- reward, discount gamma^tau, terminal: the logged SMDP decision's, unchanged; next state from next_obs.

Loss per batch (Kumar et al. 2020, discrete CQL(H)): the Double-DQN TD loss (MSE like the paper's DTQN, or
Huber) plus alpha * mean_s [logsumexp_a Q(s, a) - Q(s, a_logged)], which pushes down the Q values of
headings the data never took relative to the logged one, so the greedy policy stays near the data. Target
network by hard copy. The checkpoint (common.networks.load_encomp reads it) is what
actors/policies/encomp.py acts with.

A log bigger than --max-transitions is subsampled uniformly in one pass (reservoir sampling), so memory stays
bounded. Rows with non-finite values or a chosen subgoal on top of the agent (no direction) are dropped and
counted.

    python -m learner.cql --log runs/haven/log --out runs/encomp/checkpoint.pt --updates 50000
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from common.checkpoint import save_checkpoint
from common.config import ConfigError, parse_cli, to_dict
from common.files import check_writable_file
from common.features import FEATURE_NAMES
from common.lstm_model import EnCoMPNetConfig, EnCoMPQNetwork, encomp_to_dict, heading_bin
from common.runinfo import write_run_record
from learner.log import LogError, ReadReport, iter_transitions

log = logging.getLogger("learner.cql")

FIELDS: dict[str, np.dtype] = {
    "state": np.dtype(np.float32), "mask": np.dtype(np.uint8), "action": np.dtype(np.int64),
    "reward": np.dtype(np.float32), "discount": np.dtype(np.float32), "next_state": np.dtype(np.float32),
    "next_mask": np.dtype(np.uint8), "terminal": np.dtype(np.uint8),
}  # fmt: skip
"""The arrays of an offline heading dataset, one row per transition."""


@dataclasses.dataclass
class CQLConfig:
    """`python -m learner.cql`: train the EnCoMP baseline offline from a HAVEN run's MCAP log."""

    log: tuple[str, ...] = ()
    """HAVEN run directories, their log/ directories or MCAP files (the learner/log/ layout)."""
    out: str = "runs/encomp/checkpoint.pt"
    """Checkpoint to write (atomically; a run record goes next to it)."""
    updates: int = 20_000
    """Gradient steps."""
    batch_size: int = 256
    """Transitions per step, sampled uniformly."""
    lr: float = 3e-4
    """Adam learning rate."""
    alpha: float = 1.0
    """Weight of the conservative term (0 = plain offline Double DQN)."""
    loss: str = "mse"
    """TD loss: 'mse' or 'huber'."""
    huber_delta: float = 10.0
    """Huber transition point when loss = 'huber'."""
    grad_clip: float = 10.0
    """Global gradient-norm clip (<= 0: none)."""
    target_period: int = 500
    """Steps between hard copies of the online network into the target network."""
    hidden: int = 256
    """Width of the Q-network's hidden layers."""
    n_layers: int = 2
    """Hidden layers of the Q-network."""
    max_transitions: int = 400_000
    """Transitions kept in memory (a uniform subsample of a bigger log)."""
    seed: int = 0
    """Seeds the subsample, the network initialization and batch sampling."""
    torch_threads: int = 1
    """Intra-op threads for torch."""
    progress_every: int = 1000
    """Steps between progress lines."""


@dataclasses.dataclass
class HeadingDataset:
    """Offline transitions in heading form; each field of `FIELDS` is an array with one row per transition."""

    arrays: dict[str, np.ndarray]
    seen: int = 0
    """Valid transitions read from the log (more than kept when it was subsampled)."""
    dropped: int = 0
    """Logged transitions that could not be mapped (non-finite values, no direction)."""

    def __len__(self) -> int:
        return len(self.arrays["action"])

    def sample(self, rng: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        idx = rng.integers(0, len(self), batch_size)
        return {name: torch.from_numpy(a[idx]) for name, a in self.arrays.items()}


def heading_transitions(batch: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], int]:
    """Map a logged transition batch (wire layout) to heading rows; returns the rows and how many were dropped.

    Raises ValueError when the batch lacks a field or its shapes disagree.
    """
    try:
        obs = np.asarray(batch["obs"], dtype=np.float32)
        next_obs = np.asarray(batch["next_obs"], dtype=np.float32)
        action = np.asarray(batch["action"], dtype=np.int64)
        rows = {
            "mask": np.asarray(batch["obs_mask"]).astype(np.uint8),
            "reward": np.asarray(batch["reward"], dtype=np.float32),
            "discount": np.asarray(batch["discount"], dtype=np.float32),
            "next_mask": np.asarray(batch["next_obs_mask"]).astype(np.uint8),
            "terminal": np.asarray(batch["terminal"]).astype(np.uint8),
        }
    except KeyError as exc:
        raise ValueError(f"transition batch lacks {exc}") from None
    if obs.ndim != 4 or next_obs.shape != obs.shape:
        raise ValueError(f"obs and next_obs must both be (B, C, k, F), got {obs.shape} and {next_obs.shape}")
    b, c = obs.shape[:2]
    if action.shape != (b,) or rows["mask"].shape != (b, c) or rows["next_mask"].shape != (b, c):
        raise ValueError("transition batch: action, obs_mask or next_obs_mask disagree with obs")
    if any(rows[k].shape != (b,) for k in ("reward", "discount", "terminal")):
        raise ValueError("transition batch: reward, discount or terminal disagree with obs")
    rows["state"], rows["next_state"] = obs[:, :, -1], next_obs[:, :, -1]
    in_range = (action >= 0) & (action < c)
    chosen = obs[np.arange(b), np.where(in_range, action, 0), -1]  # (B, F)
    direction = chosen[:, 9:11]  # cx - x, cy - y of the chosen subgoal
    rows["action"] = heading_bin(direction)
    finite = np.isfinite(rows["state"]).all(axis=(1, 2)) & np.isfinite(rows["next_state"]).all(axis=(1, 2))
    finite &= np.isfinite(rows["reward"]) & np.isfinite(rows["discount"])
    keep = in_range & finite & (np.hypot(direction[:, 0], direction[:, 1]) > 1e-6)
    return {name: np.ascontiguousarray(rows[name][keep], dtype=FIELDS[name]) for name in FIELDS}, int(b - keep.sum())


def load_dataset(
    sources: Iterable[str], max_transitions: int, seed: int = 0, report: ReadReport | None = None
) -> HeadingDataset:
    """Every logged transition of `sources` in heading form, or a uniform subsample of `max_transitions`.

    Raises LogError for a missing or non-MCAP source and ValueError when nothing usable is in it.
    """
    if max_transitions < 1:
        raise ValueError(f"max_transitions must be >= 1, got {max_transitions}")
    paths = list(sources)  # files, log directories or run directories (learner.log.log_files)
    if not paths:
        raise ValueError("no log given (--log RUN_DIR)")
    rng = np.random.default_rng([seed, 0xC91])
    parts: list[dict[str, np.ndarray]] = []
    kept: dict[str, np.ndarray] | None = None  # the reservoir, once the log outgrows max_transitions
    seen = dropped = 0
    for batch in iter_transitions(paths, report=report):
        try:
            rows, n_dropped = heading_transitions(batch)
        except ValueError as exc:
            dropped += len(np.asarray(batch.get("action", ())))
            log.warning("dropped a malformed logged batch: %s", exc)
            continue
        dropped += n_dropped
        n = len(rows["action"])
        if kept is None:
            parts.append(rows)
            if seen + n >= max_transitions:
                kept = {name: np.concatenate([p[name] for p in parts])[:max_transitions] for name in FIELDS}
                extra = {name: a[n - (seen + n - max_transitions) :] for name, a in rows.items()}
                parts = []
                _reservoir(kept, extra, max_transitions, rng)
        else:
            _reservoir(kept, rows, seen, rng)
        seen += n
    if kept is None:
        if not parts:
            raise ValueError(f"no usable transition in {[str(p) for p in paths]} ({dropped} dropped)")
        kept = {name: np.concatenate([p[name] for p in parts]) for name in FIELDS}
    return HeadingDataset(kept, seen, dropped)


def _reservoir(kept: dict[str, np.ndarray], rows: dict[str, np.ndarray], seen: int, rng: np.random.Generator) -> None:
    """Algorithm R over a batch: row j (the (seen + j)-th valid transition overall) replaces a random slot
    with probability capacity / (seen + j + 1)."""
    n = len(rows["action"])
    if n == 0:
        return
    capacity = len(kept["action"])
    slot = rng.integers(0, seen + np.arange(n) + 1)
    src = np.flatnonzero(slot < capacity)
    # Two rows of one batch may draw the same slot; the later one wins, as it would one row at a time.
    last = np.unique(slot[src][::-1], return_index=True)[1]
    src = src[::-1][last]
    for name in FIELDS:
        kept[name][slot[src]] = rows[name][src]


def cql_loss(
    q_all: torch.Tensor,
    action: torch.Tensor,
    target: torch.Tensor,
    alpha: float,
    loss: str = "mse",
    huber_delta: float = 10.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(total, td, conservative) losses of Q values q_all (B, A) at logged actions (B,) against targets (B,).

    td = mean 0.5 (y - Q(s, a))^2 (or Huber), conservative = mean [logsumexp_a Q(s, a) - Q(s, a_logged)]
    (>= 0), total = td + alpha * conservative.
    """
    q = q_all.gather(1, action[:, None]).squeeze(1)
    if loss == "mse":
        td = 0.5 * (target - q).square().mean()
    elif loss == "huber":
        td = F.huber_loss(q, target, delta=huber_delta)
    else:
        raise ValueError(f"loss must be 'mse' or 'huber', got {loss!r}")
    conservative = (torch.logsumexp(q_all, dim=1) - q).mean()
    return td + alpha * conservative, td, conservative


class CQL:
    """Online EnCoMP network, its target copy and Adam; `update` takes one CQL step on a sampled batch."""

    def __init__(self, online: EnCoMPQNetwork, cfg: CQLConfig):
        bad = cfg.loss not in ("mse", "huber") or cfg.alpha < 0 or cfg.lr <= 0
        if bad or cfg.target_period < 1 or cfg.batch_size < 1:
            raise ValueError(f"bad CQL settings: loss {cfg.loss!r}, alpha {cfg.alpha}, lr {cfg.lr}, "
                             f"target_period {cfg.target_period}, batch_size {cfg.batch_size}")  # fmt: skip
        self.cfg = cfg
        self.online = online.train()
        self.target = copy.deepcopy(online).eval().requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=cfg.lr)
        self.updates = 0

    def update(self, batch: Mapping[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step; returns loss, td, conservative, mean Q of the logged actions and the grad norm."""
        cfg = self.cfg
        with torch.no_grad():
            best = self.online(batch["next_state"], batch["next_mask"]).argmax(1, keepdim=True)
            bootstrap = self.target(batch["next_state"], batch["next_mask"]).gather(1, best).squeeze(1)
            y = batch["reward"] + batch["discount"] * (1.0 - batch["terminal"].float()) * bootstrap
        q_all = self.online(batch["state"], batch["mask"])
        total, td, conservative = cql_loss(q_all, batch["action"], y, cfg.alpha, cfg.loss, cfg.huber_delta)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        max_norm = cfg.grad_clip if cfg.grad_clip > 0 else math.inf
        grad_norm = float(torch.nn.utils.clip_grad_norm_(self.online.parameters(), max_norm))
        if math.isfinite(grad_norm):  # a NaN/inf step would poison every weight
            self.optimizer.step()
            self.updates += 1
            if self.updates % cfg.target_period == 0:
                self.target.load_state_dict(self.online.state_dict())
        q_data = q_all.detach().gather(1, batch["action"][:, None])
        return {
            "loss": float(total.detach()), "td": float(td.detach()), "conservative": float(conservative.detach()),
            "mean_q": float(q_data.mean()), "grad_norm": grad_norm,
        }  # fmt: skip

    def state_dict(self) -> dict[str, Any]:
        return {
            "model": encomp_to_dict(self.online.cfg),
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }


def train(cfg: CQLConfig, dataset: HeadingDataset | None = None) -> tuple[CQL, list[dict[str, float]]]:
    """Load the log (unless `dataset` is given), run cfg.updates steps, write the checkpoint; returns the
    trainer and the per-step stats."""
    check_writable_file(cfg.out, "--out")  # before the log is read and the steps taken, not at the save
    torch.set_num_threads(cfg.torch_threads)
    if dataset is None:
        report = ReadReport()
        dataset = load_dataset(cfg.log, cfg.max_transitions, cfg.seed, report)
        log.info("log: %s", report.summary())
    log.info("dataset: %d transitions kept of %d read, %d dropped; heading bins %s", len(dataset), dataset.seen,
             dataset.dropped, np.bincount(dataset.arrays["action"], minlength=8).tolist())  # fmt: skip
    n_candidates, n_features = dataset.arrays["state"].shape[1:]
    if n_features != len(FEATURE_NAMES):
        raise ConfigError(
            f"EnCoMP's state is the paper's {len(FEATURE_NAMES)}-D candidate features (its policy builds them at act "
            f"time); this log's transitions carry {n_features}: train it on a haven-paper run's log"
        )
    torch.manual_seed(cfg.seed)
    sizes = EnCoMPNetConfig(n_candidates=n_candidates, n_features=n_features, hidden=cfg.hidden, n_layers=cfg.n_layers)
    net = EnCoMPQNetwork(sizes)
    trainer = CQL(net, cfg)
    rng = np.random.default_rng([cfg.seed, 0x5A3])
    history: list[dict[str, float]] = []
    start = time.monotonic()
    for step in range(1, cfg.updates + 1):
        stats = trainer.update(dataset.sample(rng, cfg.batch_size))
        history.append(stats)
        if cfg.progress_every and (step % cfg.progress_every == 0 or step == cfg.updates):
            recent = history[-cfg.progress_every :]
            mean = {key: float(np.mean([s[key] for s in recent])) for key in stats}
            rate = step / max(time.monotonic() - start, 1e-9)
            print(f"[{step}/{cfg.updates}] loss {mean['loss']:.4g} td {mean['td']:.4g} conservative "
                  f"{mean['conservative']:.3f} mean Q {mean['mean_q']:.3g} | {rate:.0f} steps/s, "
                  f"ETA {(cfg.updates - step) / rate:.0f} s", flush=True)  # fmt: skip
    out = Path(cfg.out)
    save_checkpoint(out, {
        "encomp": trainer.state_dict(),
        "config": to_dict(cfg),
        "dataset": {"transitions": len(dataset), "seen": dataset.seen, "dropped": dataset.dropped},
    })  # fmt: skip
    write_run_record(out.parent, to_dict(cfg), "cql")
    return trainer, history


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        cfg = parse_cli(CQLConfig, sys.argv[1:] if argv is None else argv, __doc__)
        if cfg.updates < 1:
            raise ConfigError(f"--updates must be >= 1, got {cfg.updates}")
        train(cfg)
    except (ConfigError, LogError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {cfg.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
