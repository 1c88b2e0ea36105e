"""The 3D-transfer bridge: loop time per control period, and the bridged policy against pure 2D.

    python bench/bridge.py [--maps 5] [--map-start 0] [--episode-seed 0] [--checkpoint FILE]
                           [--motion speed-loop|smoothed] [--transport zenoh|rclpy|both]

1. Loop time (one core, as a robot's companion computer would give it): the bridge's work per control
   period on the simulated robot - decode (PointCloud2 + Odometry CDR + the enemies message), perceive
   (PolyGen + persistence filter), act (candidates, features, history and the DTQN when a decision is
   due, then the tracker and the twist) - against the 10 Hz budget of 100 ms. The
   selector is the DTQN of --checkpoint, or a freshly initialized DTQN of the same architecture (the same
   cost). Baseline in the same process: one low-level step of the 2D HavenNav env with the same DTQN
   (world physics included), i.e. what the policy costs when perception is free.
2. Outcomes: the same maps and episode seed, the same selector, bridged (lockstep) versus pure 2D
   (``actors.rollout.run_episode``), per --transport: 'zenoh' - simulated robot and bridge in this process
   over real Zenoh sessions on loopback; 'rclpy' - the simulated robot as a ROS 2 node in a second process
   (``python -m actors.bridge.ros2_robot``) and the bridge as a ROS 2 node here, over DDS on this machine
   (Fast DDS; a domain of this run's own); 'both'. Each bridged run also reports the bridge's own time per
   control period (decode, perceive, act, publish: its status's loop_ms) against the 10 Hz budget, and the
   lockstep wall time per period (robot and bridge, 2 cores shared). The selector is 'goal' (always the goal
   candidate) and, with --checkpoint, also the DTQN.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy loads: one core, as the budget says

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from actors.bridge.config import BridgeConfig  # noqa: E402
from actors.bridge.planner import BridgePlanner, make_selector  # noqa: E402
from actors.policies.goal import GoalPolicy  # noqa: E402
from actors.bridge.sim_robot import SimRobot, SimRobotConfig, drive_in_process, run_bridged_episode  # noqa: E402
from actors.bridge.zenoh_io import Bridge  # noqa: E402
from actors.env import HavenNavEnv  # noqa: E402
from actors.policies.haven import HavenPolicy  # noqa: E402
from actors.rollout import policy_env, run_episode  # noqa: E402
from common.checkpoint import save_checkpoint  # noqa: E402
from common.config import EnvConfig, ModelConfig  # noqa: E402
from common.model import DTQN, model_to_dict  # noqa: E402
from common.pipeline import pipeline_record  # noqa: E402

BUDGET_MS = 100.0
METRICS = ("success", "collision", "exposure", "exposure_fraction", "time_to_goal", "path_length", "min_clearance")


def fresh_checkpoint(directory: str) -> str:
    """A freshly initialized DTQN in the learner's checkpoint layout (same cost as trained weights)."""
    torch.manual_seed(0)
    cfg = ModelConfig()
    path = str(Path(directory) / "fresh-dtqn.pt")
    state = {"dqn": {"model": model_to_dict(cfg), "online": DTQN(cfg).state_dict(), "updates": 0}}
    save_checkpoint(path, {**state, "pipeline": pipeline_record(EnvConfig())})
    return path


def percentiles(values_s: list[float]) -> str:
    ms = 1e3 * np.asarray(values_s)
    return f"median {np.median(ms):6.2f}  p95 {np.percentile(ms, 95):6.2f}  max {ms.max():6.2f} ms"


def loop_time(maps: list[int], episode_seed: int, checkpoint: str, robot: SimRobotConfig) -> None:
    bridge = BridgeConfig(selector="dtqn", checkpoint=checkpoint, progress_seconds=0.0)
    timings: dict[str, list[float]] = {}
    for map_seed in maps:
        cfg = dataclasses.replace(robot, map_seed=map_seed, episode_seed=episode_seed)
        drive_in_process(SimRobot(cfg), BridgePlanner(bridge), timings)
    t = {k: np.asarray(v) for k, v in timings.items()}
    total = t["decode"] + t["perceive"] + t["act"]
    decided = t["decided"] > 0
    print(f"1. Bridge loop time per control period, one core ({len(total)} periods on maps {maps[0]}..{maps[-1]}, DTQN selector)")
    print(f"   decode (cloud + odometry + enemies)   {percentiles(t['decode'])}")
    print(f"   perceive (PolyGen + persistence)      {percentiles(t['perceive'])}")
    print(f"   act, decision periods ({decided.sum():4d})        {percentiles(t['act'][decided])}")
    print(f"   act, tracking periods ({(~decided).sum():4d})        {percentiles(t['act'][~decided])}")
    print(f"   total                                 {percentiles(total)}")
    print(f"   budget {BUDGET_MS:.0f} ms (10 Hz): p95 uses {np.percentile(total, 95) * 1e3 / BUDGET_MS * 100:.0f} %, "
          f"max {total.max() * 1e3 / BUDGET_MS * 100:.0f} %; periods over budget: {(total * 1e3 > BUDGET_MS).sum()}")
    print(f"   (not the bridge's: the simulated robot's scan + CDR encoding {percentiles(t['sensors'])})")

    policy = HavenPolicy(checkpoint=checkpoint)
    steps, seconds = 0, 0.0
    for map_seed in maps:
        env = HavenNavEnv(policy_env(policy, EnvConfig()))  # the checkpoint's pipeline, as the bridge builds it
        obs, info = env.reset(options={"map_seed": map_seed, "episode_seed": episode_seed})
        done = False
        while not done:
            start = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(policy.select(obs, info))
            seconds += time.perf_counter() - start
            steps += info["tau"]
            done = terminated or truncated
    per_step = seconds / steps
    print(f"   baseline, 2D HavenNav with the same DTQN: {per_step * 1e3:.2f} ms per low-level step (mean, {steps} steps); "
          f"bridge mean / 2D = {total.mean() / per_step:.1f}x")


def mean(rows: list[dict], key: str) -> float:
    values = [r[key] for r in rows if r[key] is not None and not (isinstance(r[key], float) and math.isnan(r[key]))]
    return float(np.mean(values)) if values else math.nan


def timed(base: type[Bridge]) -> type[Bridge]:
    """``base`` keeping each control period's loop time (ms: its status's loop_ms) in the class's ``loop_times``."""

    class Timed(base):
        loop_times: list[float] = []

        def step(self):
            command = super().step()
            Timed.loop_times.append(self.loop_ms)
            return command

    return Timed


def zenoh_episode(cfg: BridgeConfig, robot: SimRobotConfig) -> tuple[dict, dict, list[float]]:
    kind = timed(Bridge)
    result, stats = run_bridged_episode(cfg, robot, bridge_type=kind)
    return result, stats, kind.loop_times


def dds_episode(cfg: BridgeConfig, robot: SimRobotConfig, domain: int) -> tuple[dict, dict, list[float]]:
    """The robot node in a child process, the bridge node here (lockstep), both on DDS ``domain``."""
    from actors.bridge.ros2_transport import Ros2Bridge, Ros2Node

    cfg = dataclasses.replace(cfg, trigger="cloud", ros2=dataclasses.replace(cfg.ros2, domain_id=domain))
    node = Ros2Node(cfg.ros2)
    bridge = timed(Ros2Bridge)(cfg, node.node)
    stop = threading.Event()
    thread = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
    thread.start()
    args = ["--robot.map-seed", str(robot.map_seed), "--robot.episode-seed", str(robot.episode_seed), "--robot.motion",
            robot.motion, "--robot.lockstep", "--ros2.domain-id", str(domain), "--result-topic", ""]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    try:
        done = subprocess.run([sys.executable, "-m", "actors.bridge.ros2_robot", *args], env=env, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"the robot process failed: {done.stderr[-2000:]}")
        result = json.loads(done.stdout.strip().splitlines()[-1])
    finally:
        stop.set()
        thread.join(timeout=10.0)
        bridge.close()
        node.close()
    return result, dict(bridge.stats), bridge.loop_times


def outcomes(maps: list[int], episode_seed: int, name: str, selector_cfg: BridgeConfig, robot: SimRobotConfig,
             transports: list[str]) -> None:  # fmt: skip
    two_d: list[dict] = []
    bridged: dict[str, list[dict]] = {t: [] for t in transports}
    loop_ms: dict[str, list[float]] = {t: [] for t in transports}
    wall_per_step: dict[str, list[float]] = {t: [] for t in transports}
    domain = 1 + os.getpid() % 200
    print(f"\n2. Outcomes, selector {name!r}, episode seed {episode_seed}, motion {robot.motion!r}")
    print("   map | 2D: success collision exposure(s) time(s) clearance(m) | "
          + " | ".join(f"bridged over {t}: the same, bridge drops" for t in transports))  # fmt: skip

    def row(m: dict) -> str:
        ttg = "  -  " if m["time_to_goal"] is None or math.isnan(m["time_to_goal"]) else f"{m['time_to_goal']:5.1f}"
        return f"{m['success']:.0f} {m['collision']:.0f} {m['exposure']:6.2f} {ttg} {m['min_clearance']:5.2f}"

    for map_seed in maps:
        selector = GoalPolicy() if selector_cfg.selector == "goal" else make_selector(selector_cfg)
        planar = run_episode(selector, True, EnvConfig(), map_seed, episode_seed)
        two_d.append(planar)
        cells = []
        for transport in transports:
            cfg = dataclasses.replace(robot, map_seed=map_seed, episode_seed=episode_seed)
            start = time.perf_counter()
            if transport == "zenoh":
                result, stats, times = zenoh_episode(selector_cfg, cfg)
            else:
                result, stats, times = dds_episode(selector_cfg, cfg, domain)
            wall_per_step[transport].append((time.perf_counter() - start) / max(result["steps"], 1))
            bridged[transport].append(result)
            loop_ms[transport].extend(times)
            drops = sum(v for k, v in stats.items() if k.startswith("dropped") or k in ("sync_timeouts", "perception_errors"))
            cells.append(f"{row(result)} {drops}")
        print(f"   {map_seed:3d} | {row(planar)} | " + " | ".join(cells))
    exposure_2d, ttg_2d = mean(two_d, "exposure"), mean(two_d, "time_to_goal")
    for transport in transports:
        rows = bridged[transport]
        print(f"   mean over {transport}: " + "  ".join(f"{k} 2D {mean(two_d, k):.3f} / bridged {mean(rows, k):.3f}" for k in METRICS))
        ratio = mean(rows, "exposure") / exposure_2d if exposure_2d > 0 else math.nan
        ms = np.asarray(loop_ms[transport])
        print(f"   bridged / 2D over {transport}: exposure {ratio:.2f}x, time to goal {mean(rows, 'time_to_goal') / ttg_2d:.2f}x")
        print(f"   bridge loop over {transport} ({len(ms)} periods): median {np.median(ms):.1f} ms, p95 {np.percentile(ms, 95):.1f} ms, "
              f"max {ms.max():.1f} ms, over the {BUDGET_MS:.0f} ms budget: {(ms > BUDGET_MS).sum()}; lockstep wall "
              f"{np.mean(wall_per_step[transport]) * 1e3:.1f} ms per period (robot + bridge, 2 cores shared)")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--maps", type=int, default=5, help="evaluation maps to run")
    parser.add_argument("--map-start", type=int, default=0, help="first map seed")
    parser.add_argument("--episode-seed", type=int, default=0)
    parser.add_argument("--checkpoint", default="", help="trained weights (learner checkpoint); default: fresh DTQN")
    parser.add_argument("--motion", default="speed-loop", choices=("speed-loop", "smoothed"), help="simulated robot motion")
    parser.add_argument("--transport", default="zenoh", choices=("zenoh", "rclpy", "both"),
                        help="the bridged runs' transport: Zenoh, ROS 2 over DDS (the ros2 extra), or both side by side")
    args = parser.parse_args()
    torch.set_num_threads(1)
    maps = list(range(args.map_start, args.map_start + args.maps))
    robot = SimRobotConfig(motion=args.motion)
    transports = ["zenoh", "rclpy"] if args.transport == "both" else [args.transport]
    if "rclpy" in transports:  # DDS on this machine only
        os.environ.update(ROS_LOCALHOST_ONLY="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = args.checkpoint or fresh_checkpoint(tmp)
        loop_time(maps, args.episode_seed, checkpoint, robot)
        outcomes(maps, args.episode_seed, "goal", BridgeConfig(selector="goal", progress_seconds=0.0), robot, transports)
        if args.checkpoint:
            dtqn = BridgeConfig(selector="dtqn", checkpoint=args.checkpoint, progress_seconds=0.0)
            outcomes(maps, args.episode_seed, "dtqn", dtqn, robot, transports)


if __name__ == "__main__":
    main()
