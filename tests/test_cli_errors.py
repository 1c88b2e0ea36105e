"""Bad input on the command line: one clear line on stderr, a non-zero exit, nothing hung and nothing left behind.

Each test runs the real entry point, as a process where exit codes, signals and ports matter and in this
process where only the message does, on real files and real Zenoh sessions on 127.0.0.1.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import learner.__main__ as learner_main_module
from actors.__main__ import main as actors_main
from actors.evaluate import main as eval_main
from common.checkpoint import load_checkpoint
from common.config import ActorConfig, ConfigError, LearnerConfig, ZenohConfig, parse_cli
from common.link import LocalLink
from common.zenoh_session import free_tcp_endpoint
from deploy.make_configs import make_deployment
from learner.__main__ import main as learner_main
from learner.__main__ import run
from learner.learner import Learner
from tests.test_training import small_config

REPO = Path(__file__).resolve().parents[1]
EXIT_TIMEOUT_S = 180.0
"""Only bounds a hang: every command here ends in seconds, but a loaded 2-core machine may be slow."""


def command(module: str, *args: str, timeout: float = EXIT_TIMEOUT_S) -> subprocess.CompletedProcess:
    """Run ``python -m module args`` to its end (a hang fails the test at the timeout)."""
    return subprocess.run(
        [sys.executable, "-m", module, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def one_error_line(stderr: str) -> str:
    """The single line of stderr, which must be an 'error: ...' line and no traceback."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert "Traceback" not in stderr and len(lines) == 1 and lines[0].startswith("error: "), stderr
    return lines[0]


def help_text(module: str) -> str:
    """``--help`` of a command as one line of words (tyro wraps and boxes it)."""
    result = command(module, "--help")
    assert result.returncode == 0, result.stderr
    return " ".join(result.stdout.replace("│", " ").split())


def port_is_free(endpoint: str) -> bool:
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    try:
        with socket.create_server((host, int(port))):
            return True
    except OSError:
        return False


@pytest.fixture(scope="module")
def dtqn_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A learner checkpoint of an untrained DTQN, written by the learner itself."""
    run_dir = tmp_path_factory.mktemp("dtqn")
    Learner(small_config(run_dir), LocalLink(), run_dir).checkpoint()
    return run_dir / "checkpoint.pt"


# -- 1. the learner: the whole config is checked before a session or a file is opened ---------------------


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--dqn.loss", "foo"], "--dqn.loss must be one of 'mse', 'huber'"),
        (["--model.history", "2"], "--model.history (2) must equal --actor.env.candidates.history (3)"),
        (["--actor.policy", "lstm"], "--actor.policy lstm trains an lstm network: it needs --model.arch lstm"),
        (["--actor.policy", "pf-fov", "--spawn-actors", "1"], "--actor.policy pf-fov: the learner trains haven"),
        (["--actor.checkpoint", "x.pt", "--spawn-actors", "1"], "--actor.checkpoint is not for the learner's actors"),
    ],
)
def test_a_learner_config_error_is_one_line_and_leaves_no_process_port_or_file(
    tmp_path: Path, args: list[str], says: str
) -> None:
    endpoint = free_tcp_endpoint()
    result = command("learner", "--run-dir", str(tmp_path / "run"), "--endpoint", endpoint, *args)
    assert result.returncode == 2
    assert says in one_error_line(result.stderr)
    assert not (tmp_path / "run").exists()
    assert port_is_free(endpoint)


def test_a_failure_after_the_session_opened_closes_it_exits_and_keeps_the_run_record(tmp_path: Path) -> None:
    """A --resume whose checkpoint turns out unreadable fails once the session is up: the process still ends,
    releases its port, and the run dir keeps the record of what ran, with no new log or metrics."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoint.pt").write_bytes(b"not a checkpoint")
    (run_dir / "run-learner.json").write_text('{"the": "first run"}')
    endpoint = free_tcp_endpoint()
    result = command("learner", "--run-dir", str(run_dir), "--endpoint", endpoint, "--resume")
    assert result.returncode == 2
    assert "is not a readable checkpoint" in one_error_line(result.stderr)
    assert port_is_free(endpoint)
    assert sorted(p.name for p in run_dir.iterdir()) == ["checkpoint.pt", "run-learner.json"]
    assert json.loads((run_dir / "run-learner.json").read_text()) == {"the": "first run"}


def test_after_the_run_a_signal_ends_the_learner_again(tmp_path: Path) -> None:
    """main() turns SIGINT/SIGTERM into a clean stop during the run; once it is over they act as before, so
    nothing that still runs at exit can make the process survive them."""
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    code = learner_main(["--run-dir", str(tmp_path / "run"), "--endpoint", free_tcp_endpoint(), "--max-minutes", "0.01",
                         "--demos.route-episodes", "0"])  # fmt: skip
    assert code == 0
    assert {sig: signal.getsignal(sig) for sig in before} == before


# -- 2. python -m actors and the learner: one line where a traceback was ----------------------------------


@pytest.mark.parametrize(
    ("case", "says"),
    [
        ("missing", "--checkpoint: no checkpoint at"),
        ("corrupt", "is not a readable checkpoint"),
        ("wrong-kind", "the lstm policy needs an LSTM Q-network"),
    ],
)
def test_a_bad_checkpoint_is_one_line(tmp_path: Path, dtqn_checkpoint: Path, case: str, says: str) -> None:
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(dtqn_checkpoint.read_bytes()[:300])
    policy, path = {
        "missing": ("haven", tmp_path / "none.pt"),
        "corrupt": ("haven", corrupt),
        "wrong-kind": ("lstm", dtqn_checkpoint),
    }[case]
    result = command("actors", "--policy", policy, "--checkpoint", str(path), "--episodes", "1")
    assert result.returncode == 2
    assert says in one_error_line(result.stderr)


def test_an_unwritable_render_path_is_refused_before_any_episode(tmp_path: Path, capsys) -> None:
    (tmp_path / "file").write_text("")
    code = actors_main(["--policy", "pf-fov", "--episodes", "1", "--render", str(tmp_path / "file" / "x.png")])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert "--render" in one_error_line(err) and "is not a directory" in err


def test_an_unwritable_run_dir_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    result = command("learner", "--run-dir", str(tmp_path / "file" / "run"), "--endpoint", free_tcp_endpoint())
    assert result.returncode == 2
    assert "--run-dir" in one_error_line(result.stderr)


def test_a_bad_json5_zenoh_config_is_one_line_for_actors_and_learner(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    for module, args in (("actors", ["--train"]), ("learner", ["--run-dir", str(tmp_path / "run")])):
        result = command(module, *args, "--zenoh.config-file", str(bad))
        assert result.returncode == 2
        assert "invalid Zenoh configuration" in one_error_line(result.stderr)
    assert not (tmp_path / "run").exists()


def test_training_actors_that_cannot_reach_their_tls_router_say_so_in_one_line(tmp_path: Path) -> None:
    """The deployment's TLS client config, with no router running at its endpoint."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    deployment = make_deployment(tmp_path / "secrets", ["hostb"], port=port)
    config = deployment.actor_configs["hostb"]
    result = command("actors", "--train", "--zenoh.config-file", str(config), "--actor-id", "hostb", "--num", "2")
    assert result.returncode == 1
    assert "cannot open the Zenoh session" in one_error_line(result.stderr)


def test_ctrl_c_during_a_local_run_prints_the_finished_episodes_and_exits_130() -> None:
    # SIGINT as a terminal delivers it (a shell may have started this test with SIGINT ignored).
    proc = subprocess.Popen(
        [sys.executable, "-m", "actors", "--policy", "pf-fov", "--episodes", "1000"], cwd=REPO,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        finished = 0
        for line in proc.stdout:  # the per-episode lines, flushed as each episode ends
            finished += line.startswith("[")
            if finished == 2:
                break
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=EXIT_TIMEOUT_S)
    finally:
        proc.kill()
    assert proc.returncode == 130
    assert "Traceback" not in err and "interrupted after" in err
    summary = [line for line in out.splitlines() if line.startswith("pf-fov: ")]
    assert len(summary) == 1 and int(summary[0].split()[1]) >= 2


@pytest.mark.parametrize("workers", ["1", "2"])  # episodes in this process, or in a pool of workers
def test_sigterm_stops_an_evaluation_as_ctrl_c_does_and_keeps_its_episodes(tmp_path: Path, workers: str) -> None:
    """A batch script's or service manager's stop: exit 130 with the one-line message, no traceback from
    the workers, and the episodes finished before it still in the results file."""
    out_dir = tmp_path / "eval"
    episodes = out_dir / "episodes-goal.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "actors", "eval", "--methods", "goal", "--maps", "0", "50", "--episodes", "2",
         "--workers", workers, "--no-progress", "--gallery-maps", "--out", str(out_dir)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + EXIT_TIMEOUT_S
        while not (episodes.exists() and len(episodes.read_text().splitlines()) >= 2):  # a header and a row
            assert proc.poll() is None and time.monotonic() < deadline, "no episode finished"
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=EXIT_TIMEOUT_S)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted: finished episodes are saved" in err
    with episodes.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert 1 <= len(rows) < 100 and all(row["method"] == "goal" for row in rows)


# -- 3. training is explicit ---------------------------------------------------------------------------


def test_a_learned_policy_without_checkpoint_asks_for_one_instead_of_training(capsys) -> None:
    assert actors_main(["--policy", "haven", "--episodes", "1"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "haven needs --checkpoint" in line and "--train" in line


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--train", "--policy", "pf-fov"], "--train: pf-fov has no training actors"),
        (["--train", "--checkpoint", "x.pt"], "--checkpoint is for a local run"),
        (["--evaluator"], "--evaluator is the learner's training evaluator: add --train"),
    ],
)
def test_training_options_outside_training_and_local_ones_in_it_are_refused(capsys, args, says) -> None:
    assert actors_main(args) == 2
    assert says in one_error_line(capsys.readouterr().err)


def test_the_learner_spawns_training_actors(tmp_path: Path) -> None:
    """What --spawn-actors writes for its children is a --train config, which they accept."""
    cfg = small_config(tmp_path, spawn_actors=1, evaluator=False, zenoh=ZenohConfig(endpoint=free_tcp_endpoint()))
    spawned = learner_main_module.SpawnedProcesses(tmp_path, cfg)
    spawned.stop()
    assert parse_cli(ActorConfig, ["--config", str(tmp_path / "actors.toml")], "").train


# -- 4. impossible values are refused at parse time ------------------------------------------------------


@pytest.mark.parametrize(
    ("main", "args", "says"),
    [
        (actors_main, ["--policy", "pf-fov", "--num", "0"], "--num must be >= 1, got 0"),
        (actors_main, ["--policy", "pf-fov", "--num", "-1"], "--num must be >= 1, got -1"),
        (actors_main, ["--policy", "pf-fov", "--episodes", "0"], "--episodes must be >= 1, got 0"),
        (actors_main, ["--policy", "pf-fov", "--episodes", "-3"], "--episodes must be >= 1, got -3"),
        (actors_main, ["--policy", "nope"], "--policy must be one of"),
        (actors_main, ["--policy", "pf-fov", "--env.world.dt", "0"], "--env.world.dt must be > 0"),
        (learner_main, ["--dqn.batch-size", "0"], "--dqn.batch-size must be >= 1, got 0"),
        (learner_main, ["--replay.capacity", "0"], "--replay.capacity must be >= 1"),
        (learner_main, ["--actor.train-map-seeds", "5", "5"], "--actor.train-map-seeds needs 0 <= LOW < HIGH"),
    ],
)
def test_impossible_values_are_refused_when_parsed(tmp_path: Path, monkeypatch, capsys, main, args, says) -> None:
    monkeypatch.chdir(tmp_path)  # where the learner's default run dir would go
    assert main(args) == 2
    assert says in one_error_line(capsys.readouterr().err)
    assert not any(tmp_path.iterdir())


def test_a_refused_value_in_a_config_file_is_refused_too(tmp_path: Path) -> None:
    path = tmp_path / "actors.toml"
    path.write_text('policy = "pf-fov"\nepisodes = 0\n')
    with pytest.raises(ConfigError, match="--episodes must be >= 1"):
        parse_cli(ActorConfig, ["--config", str(path)], "")


# -- 5. a failed --resume leaves the run's record; --max-minutes counts the whole run -------------------


def test_a_resume_on_a_busy_port_leaves_the_run_record_and_log_as_they_were(tmp_path: Path) -> None:
    cfg = small_config(tmp_path / "run", serial=True, max_updates=5)
    run(cfg, threading.Event())
    run_dir = tmp_path / "run"
    before = {p.relative_to(run_dir): p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    endpoint = free_tcp_endpoint()
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    with socket.create_server((host, int(port))):  # another program holds the port
        result = command("learner", "--run-dir", str(run_dir), "--endpoint", endpoint, "--resume")
    assert result.returncode == 2
    assert "Address already in use" in one_error_line(result.stderr)
    after = {p.relative_to(run_dir): p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    assert after == before


def test_max_minutes_counts_the_whole_run_across_resumes_and_help_says_so(tmp_path: Path) -> None:
    cfg = small_config(tmp_path / "run", serial=True, max_updates=30)
    first = run(cfg, threading.Event())
    spent = load_checkpoint(tmp_path / "run" / "checkpoint.pt")["counters"]["minutes"]
    # A limit the first part used up: the resumed run stops at its first check, after at most the one loop
    # pass of updates (8) before that check.
    resumed = run(dataclasses.replace(cfg, resume=True, max_updates=0, max_minutes=spent), threading.Event())
    assert first.dqn.updates <= resumed.dqn.updates <= first.dqn.updates + 8
    assert "The whole run counts, across --resume" in help_text("learner")


# -- 6. outputs are checked before the work; a child refusing its config is reported once ----------------


def test_cql_checks_its_output_before_reading_the_log_or_training(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    result = command("learner.cql", "--log", str(tmp_path / "no-log"), "--out", str(tmp_path / "file" / "c.pt"))
    assert result.returncode == 2
    assert "--out" in one_error_line(result.stderr)


def test_a_spawned_actor_that_refuses_its_config_stops_the_run_at_once(tmp_path: Path) -> None:
    cfg = small_config(tmp_path, spawn_actors=1, evaluator=False)
    # Past the learner's own validation (SpawnedProcesses takes the config as given): the child exits 2.
    cfg = dataclasses.replace(cfg, actor=dataclasses.replace(cfg.actor, policy="no-such-policy"))
    spawned = learner_main_module.SpawnedProcesses(tmp_path, cfg)
    try:
        assert spawned.procs[0].wait(timeout=EXIT_TIMEOUT_S) == 2
        with pytest.raises(learner_main_module.SpawnError, match="refused its configuration"):
            spawned.watch()
        assert spawned.restarts == 0
    finally:
        spawned.stop()


# -- 7. conventions: --config in --help and as --config=FILE, --bridge anywhere, eval names what differs -----


@pytest.mark.parametrize("module", ["actors", "learner", "learner.cql", "actors.evaluate"])
def test_help_mentions_config(module: str) -> None:
    assert "--config FILE (or --config=FILE)" in help_text(module)


def test_config_equals_file_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "actors.toml"
    path.write_text('policy = "pf-fov"\nepisodes = 3\n')
    cfg = parse_cli(ActorConfig, [f"--config={path}", "--map-seed-start", "7"], "")
    assert (cfg.policy, cfg.episodes, cfg.map_seed_start) == ("pf-fov", 3, 7)


def test_bridge_ros2_is_accepted_after_other_arguments() -> None:
    result = command("actors", "--bridge.selector", "goal", "--bridge", "ros2", "--help")
    assert result.returncode == 0 and "3D-transfer" in result.stdout


def test_a_changed_eval_config_names_the_fields_that_differ(tmp_path: Path, capsys) -> None:
    base = ["--methods", "pf-fov", "--maps", "0", "1", "--episodes", "1", "--workers", "1", "--gallery-maps",
            "--no-progress", "--out", str(tmp_path)]  # fmt: skip
    assert eval_main(base) == 0
    capsys.readouterr()
    assert eval_main([*base, "--env.world.n-enemies", "3", "3"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "env.world.n_enemies: recorded [5, 5], now [3, 3]" in line
    assert "fov_range" not in line  # only what differs


def test_the_evaluation_docs_use_the_checkpoint_the_readme_run_writes() -> None:
    checkpoint = f"{LearnerConfig().run_dir}/checkpoint.pt"
    assert checkpoint in (REPO / "README.md").read_text()
    doc = (REPO / "docs" / "evaluation.md").read_text()
    assert f"haven={checkpoint}" in doc and "runs/readme" not in doc
