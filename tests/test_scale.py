"""Scale-out: the same datasets and evaluation in-process and on a two-process Dask cluster, a
killed worker, a piece that always fails, and reruns that make only what is missing."""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from handfusion.cli import main, run_command  # noqa: E402
from handfusion.io.datasets import MANIFEST, read_manifest  # noqa: E402
from handfusion.io.joint_files import InputError  # noqa: E402
from handfusion.io.recording import read_recording  # noqa: E402
from handfusion.scale import cli as scale_cli  # noqa: E402
from handfusion.scale import runner  # noqa: E402
from handfusion.scale.frames import FrameSet, make_frames  # noqa: E402
from handfusion.scale.runner import PiecesFailed, run_pieces  # noqa: E402
from handfusion.scale.sessions import SessionSet, session_seed, simulate_dataset, simulate_piece  # noqa: E402
from handfusion.scale.wearings import WearingSet, make_wearings, wear_seed  # noqa: E402
from handfusion.sensors.depth.prepared_frames import FrameShards  # noqa: E402
from handfusion.sensors.glove.prepared_wearings import load_wearings  # noqa: E402

#: Four short sessions; session k depends only on the dataset seed and k.
SESSIONS = SessionSet(4, duration_s=1.5, seed=7, first_user=3)


@pytest.fixture(scope="module")
def client():
    """One local cluster of two worker processes for the whole module (a few seconds to start)."""
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this file
    with runner.local_cluster(2) as cluster, distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def serial_sessions(tmp_path_factory):
    """SESSIONS simulated in this process."""
    folder = tmp_path_factory.mktemp("serial")
    run = simulate_dataset(folder, SESSIONS, workers=1, progress=False)
    assert run.run.where == "in-process" and run.run.ran == SESSIONS.names
    return folder


def _digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.mcap"))}


@pytest.mark.slow
def test_a_two_worker_cluster_makes_the_serial_dataset_and_evaluation(client, serial_sessions, tmp_path):
    cluster = tmp_path / "cluster"
    made = simulate_dataset(cluster, SESSIONS, scheduler=client, progress=False)
    assert made.run.where.startswith("tcp://") and made.run.ran == SESSIONS.names
    assert _digests(cluster) == _digests(serial_sessions) and len(_digests(cluster)) == 4  # byte for byte
    assert (cluster / MANIFEST).read_text() == (serial_sessions / MANIFEST).read_text()
    for piece in read_manifest(cluster)["pieces"]:  # the manifest's digests are the files'
        assert piece["files"]["recording"]["sha256"] == _digests(cluster)[piece["file"]]
        rec = read_recording(cluster / piece["file"])
        assert rec.complete and rec.metadata["seed"] == session_seed(7, piece["index"]) == piece["seed"]
        assert rec.metadata["user"]["index"] == 3 + piece["index"]

    serial_json, cluster_json = tmp_path / "serial.json", tmp_path / "cluster.json"
    # Without the depth cache, or the cluster would take the serial run's depth estimates.
    assert main(["evaluate", str(serial_sessions), "--serial", "--json", str(serial_json), "--quiet", "--no-depth-cache"]) == 0
    address = client.scheduler.address
    assert (
        main(
            ["evaluate", str(serial_sessions), "--scheduler", address, "--json", str(cluster_json), "--quiet", "--no-depth-cache"]
        )
        == 0
    )
    assert cluster_json.read_text() == serial_json.read_text()  # every float to the last digit
    assert json.loads(cluster_json.read_text())["sessions"] == [f"session-0000{k}" for k in range(4)]


@pytest.mark.slow
def test_evaluate_keeps_the_recordings_it_could_track_and_names_the_one_it_could_not(serial_sessions, tmp_path, capsys):
    (tmp_path / "a.mcap").write_bytes((serial_sessions / "session-00000.mcap").read_bytes())
    (tmp_path / "b.mcap").write_bytes(b"not a recording")
    out = tmp_path / "e.json"
    assert main(["evaluate", str(tmp_path), "--serial", "--retries", "0", "--json", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "1 of 2 recordings failed: b.mcap (RecordingError: " in err and "not a handfusion recording" in err
    summary = json.loads(out.read_text())
    assert summary["sessions"] == ["a"] and list(summary["failed"]) == ["b.mcap"]


def _kill_first_attempt(folder: str, config: dict, piece: dict) -> dict:
    """Session 1 kills its worker process the first time it runs; every session notes its process."""
    marker = Path(folder) / "killed.pid"
    if piece["index"] == 1 and not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    (Path(folder) / f"{piece['name']}.pid").write_text(str(os.getpid()))
    return simulate_piece(folder, config, piece)


@pytest.mark.slow
def test_a_killed_worker_s_piece_runs_again_elsewhere_and_the_run_completes(client, serial_sessions, tmp_path):
    made = simulate_dataset(tmp_path, SESSIONS, scheduler=client, progress=False, piece_fn=_kill_first_attempt)
    killed = int((tmp_path / "killed.pid").read_text())
    assert int((tmp_path / "session-00001.pid").read_text()) != killed  # finished by another process
    assert made.run.ran == SESSIONS.names and made.manifest["complete"]
    assert _digests(tmp_path) == _digests(serial_sessions)
    assert not list(tmp_path.glob("*.partial"))


def _always_fails(folder: str, config: dict, piece: dict) -> dict:
    """Session 2 fails every time (each attempt noted); the others are simulated."""
    if piece["index"] == 2:
        with open(Path(folder) / "attempts.txt", "a") as f:
            f.write("x")
        raise RuntimeError("broken on purpose")
    return simulate_piece(folder, config, piece)


@pytest.mark.slow
def test_a_piece_that_always_fails_is_named_and_every_other_is_kept(client, serial_sessions, tmp_path):
    with pytest.raises(PiecesFailed) as caught:
        simulate_dataset(tmp_path, SESSIONS, scheduler=client, retries=2, progress=False, piece_fn=_always_fails)
    message = str(caught.value)
    assert "1 of 4 sessions failed" in message and "session-00002 (RuntimeError: broken on purpose)" in message
    assert (tmp_path / "attempts.txt").read_text() == "xxx"  # the first run and two retries
    assert set(caught.value.run.results) == {"session-00000", "session-00001", "session-00003"}
    manifest = read_manifest(tmp_path)
    assert not manifest["complete"] and [p["files"] is None for p in manifest["pieces"]] == [False, False, True, False]
    expected = _digests(serial_sessions)
    assert _digests(tmp_path) == {k: v for k, v in expected.items() if k != "session-00002.mcap"}

    rerun = simulate_dataset(tmp_path, SESSIONS, workers=1, progress=False)  # the fault is gone
    assert rerun.run.ran == ("session-00002",) and len(rerun.run.skipped) == 3
    assert _digests(tmp_path) == expected and rerun.manifest["complete"]


@pytest.mark.slow
def test_rerunning_an_interrupted_simulate_dataset_makes_only_the_missing_sessions(serial_sessions, tmp_path):
    # Six sessions in a process killed as soon as the second is written, before the manifest names it;
    # the first four are SESSIONS' own.
    six = (
        "import os, signal\n"
        "from handfusion.scale.sessions import SessionSet, simulate_dataset, simulate_piece\n"
        "def piece(folder, config, piece):\n"
        "    files = simulate_piece(folder, config, piece)\n"
        "    if piece['file'] == 'session-00001.mcap':\n"
        "        os.kill(os.getpid(), signal.SIGKILL)\n"
        "    return files\n"
        f"simulate_dataset({str(tmp_path)!r}, SessionSet(6, duration_s=1.5, seed=7, first_user=3), workers=1, progress=False,"
        " piece_fn=piece)"
    )
    killed = subprocess.run([sys.executable, "-c", six], timeout=300)
    assert killed.returncode == -signal.SIGKILL
    before = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in tmp_path.glob("*.mcap")}
    assert sorted(before) == ["session-00000.mcap", "session-00001.mcap"]
    # The second is on disk and not in the manifest: the rerun must take it from its file.
    assert [p["files"] is None for p in read_manifest(tmp_path)["pieces"]][1:] == [True] * 5

    sessions = SessionSet(6, duration_s=1.5, seed=7, first_user=3)
    rerun = simulate_dataset(tmp_path, sessions, workers=1, progress=False)
    names = [f"session-0000{k}" for k in range(6)]
    assert set(rerun.run.skipped) == {n.removesuffix(".mcap") for n in before}
    assert rerun.run.ran == tuple(n for n in names if f"{n}.mcap" not in before)
    assert {n: (tmp_path / n).stat().st_ino for n in before} == {n: v[0] for n, v in before.items()}  # untouched
    assert {n: (tmp_path / n).stat().st_mtime_ns for n in before} == {n: v[1] for n, v in before.items()}
    digests = _digests(tmp_path)
    assert {k: digests[k] for k in _digests(serial_sessions)} == _digests(serial_sessions)
    assert len(digests) == 6 and rerun.manifest["complete"] and not list(tmp_path.glob("*.partial"))
    assert all(read_recording(tmp_path / f"{n}.mcap").complete for n in names[4:])


def test_a_folder_of_other_settings_is_refused_by_name(serial_sessions):
    with pytest.raises(InputError, match=r"manifest\.json: .*seed differ"):
        simulate_dataset(serial_sessions, SessionSet(4, duration_s=1.5, seed=8, first_user=3), workers=1, progress=False)


def _flaky(arg):
    """Fails the first time for each argument (the attempts are counted in a file beside it)."""
    path, value = arg
    tries = Path(path)
    tries.write_text(tries.read_text() + "x" if tries.exists() else "x")
    if len(tries.read_text()) == 1:
        raise OSError(f"{path}: not yet")
    return value * 10


def test_serial_pieces_are_retried_streamed_and_skipped(tmp_path):
    seen = []
    pieces = {name: (str(tmp_path / name), k) for k, name in enumerate("abcd")}
    run = run_pieces(
        pieces,
        _flaky,
        workers=1,
        retries=1,
        progress=False,
        skip=lambda name, arg: -1 if name == "c" else None,
        on_result=lambda name, result: seen.append((name, result)),
    )
    assert run.results == {"a": 0, "b": 10, "c": -1, "d": 30} and run.ran == ("a", "b", "d") and run.skipped == ("c",)
    assert seen == [("a", 0), ("b", 10), ("d", 30)]
    with pytest.raises(PiecesFailed, match=r"1 of 1 pieces failed: e \(OSError: .*not yet\)"):
        run_pieces({"e": (str(tmp_path / "e"), 1)}, _flaky, workers=1, retries=0, progress=False)


def _scale_main(argv) -> int:
    parser = argparse.ArgumentParser(prog="handfusion")
    scale_cli.add_commands(parser.add_subparsers(dest="command", required=True))
    return run_command(parser.parse_args(argv))


def test_commands_end_bad_input_in_one_line_and_exit_code_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(runner, "CONNECT_TIMEOUT_S", 1.0)
    out = str(tmp_path / "d")
    assert _scale_main(["simulate-dataset", "-o", out, "--sessions", "2", "--scenario", "nowhere", "--quiet"]) == 2
    assert "unknown scenario 'nowhere'" in capsys.readouterr().err
    assert _scale_main(["depth-dataset", "-o", out, "--frames", "4", "--scheduler", "tcp://127.0.0.1:1", "--quiet"]) == 2
    assert "--scheduler tcp://127.0.0.1:1: no Dask scheduler answers there" in capsys.readouterr().err
    assert main(["train-depth", "--data", str(tmp_path / "nothing"), "--workdir", str(tmp_path / "w"), "--quiet"]) == 2
    assert "no dataset manifest here" in capsys.readouterr().err


@pytest.mark.slow
def test_depth_frame_shards_are_the_frames_training_generates(client, tmp_path):
    import torch

    from handfusion.sensors.depth.synth import SceneConfig, frame_rng
    from handfusion.sensors.depth.training import TrainConfig, collate, train, training_sample

    frames = FrameSet(frames=10, shard_frames=4, seed=3)
    make_frames(tmp_path / "serial", frames, workers=1, progress=False)
    made = make_frames(tmp_path / "cluster", frames, scheduler=client, progress=False)
    assert [p["stop"] - p["start"] for p in made.manifest["pieces"]] == [4, 4, 2]
    assert (tmp_path / "cluster" / MANIFEST).read_text() == (tmp_path / "serial" / MANIFEST).read_text()

    shards = FrameShards(tmp_path / "cluster")
    config = TrainConfig(seed=3)
    indices = [2, 3, 4, 5, 9, 10, 11]  # across two shards, then round the set again
    expected = collate([training_sample(frame_rng(3, i % 10), SceneConfig(), config.crop, config.jitter_mm) for i in indices])
    got = shards.batch(indices)
    assert set(got) == set(expected) and all(torch.equal(got[k], expected[k]) for k in expected)

    # Two steps on the prepared frames are the two steps that generate them.
    small = TrainConfig(steps=2, batch=3, seed=3, warmup_steps=1)
    quiet = dict(progress=False, calibrate_frames=0, refiner_frames=0, log=lambda text: None)
    torch.manual_seed(0)  # the network's initial weights
    train(small, tmp_path / "gen", tmp_path / "gen.pt", **quiet)
    torch.manual_seed(0)
    train(small, tmp_path / "data", tmp_path / "data.pt", frames=shards, **quiet)
    a, b = (torch.load(tmp_path / f"{n}.pt", weights_only=True)["state_dict"] for n in ("gen", "data"))
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_glove_wearings_are_the_same_anywhere_and_train_the_models(client, tmp_path):
    from handfusion.sensors.glove.data import simulate_wear

    wearings = WearingSet(users=2, first_user=150, wears=2, minutes=0.2, seed=5)
    make_wearings(tmp_path / "serial", wearings, workers=1, progress=False)
    make_wearings(tmp_path / "cluster", wearings, scheduler=client, progress=False)
    assert (tmp_path / "cluster" / MANIFEST).read_text() == (tmp_path / "serial" / MANIFEST).read_text()
    readings, angles, groups, info = load_wearings(tmp_path / "cluster")
    assert np.array_equal(np.unique(groups), [0, 1, 2, 3]) and info["n_users"] == 2 and info["wears_per_user"] == 2

    rng = np.random.default_rng(wear_seed(5, 151, 0))  # the third piece: user 151, first wearing
    rec = simulate_wear(151, 12.0, rng)
    offset = int(rng.integers(6))
    assert np.array_equal(readings[groups == 2], rec.readings[offset::6]) and np.array_equal(
        angles[groups == 2], rec.angles[offset::6]
    )

    model = tmp_path / "glove.npz"
    assert main(["train-glove", "--data", str(tmp_path / "cluster"), "-o", str(model), "--epochs", "1", "--quiet"]) == 0
    assert model.exists() and (tmp_path / "glove_ridge.npz").exists()
