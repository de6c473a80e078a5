"""Output streams and files: the JSON schema, OSC over loopback, the WebSocket server, Fanout, CSV and BVH."""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.frames import CloseCode
from websockets.sync.client import connect

from handfusion import conventions as cv
from handfusion.fusion.batch import track_recording
from handfusion.fusion.poses import MODALITIES, CalibrationState, FusedPose, FusedTrack
from handfusion.hand.kinematics import forward_kinematics
from handfusion.hand.model import default_hand
from handfusion.io.recording import read_recording
from handfusion.sim.session import SessionConfig, simulate_session
from handfusion.sinks.base import Fanout
from handfusion.sinks.files import CSV_COLUMNS, CsvPoseWriter, read_bvh, read_csv, track_model, write_bvh, write_csv
from handfusion.sinks.osc import OscPoseSender
from handfusion.sinks.schema import SCHEMA, pose_from_message, pose_json, pose_message
from handfusion.sinks.websocket import WebSocketPoseServer

from conftest import dofs_within_limits

# --------------------------------------------------------------------------- poses


def synthetic_pose(rng, t: float = 0.0, nan: bool = False) -> FusedPose:
    """A pose with every field random (and NaN in some, if asked)."""
    joints = rng.normal(0.0, 80.0, (cv.N_HD_JOINTS, 3)) + [0.0, 0.0, 450.0]
    dofs = rng.normal(0.0, 0.5, cv.N_DOF)
    dofs[:3] = joints[0]
    shares = rng.dirichlet(np.ones(3))
    dof_confidence, joint_confidence = rng.uniform(0, 1, cv.N_DOF), rng.uniform(0, 1, cv.N_HD_JOINTS)
    depth_confidence = rng.uniform(0, 1, cv.N_HD_JOINTS)
    if nan:  # before the pose is made: its arrays are read-only
        joints[cv.HD_INDEX["thumb_tip"]] = np.nan
        dofs[10] = np.nan
        depth_confidence[:] = np.nan
    return FusedPose(t, dofs, joints, dof_confidence, joint_confidence, shares, depth_confidence)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("sinks") / "session.mcap"
    simulate_session(SessionConfig(duration_s=3.0, seed=11, user=1), path)
    return path


@pytest.fixture(scope="module")
def track(session) -> FusedTrack:
    return track_recording(read_recording(session))


def poses_of(track: FusedTrack, count: int | None = None) -> list[FusedPose]:
    n = len(track) if count is None else count
    return [
        FusedPose(
            track.timestamps[i],
            track.dofs[i],
            track.joints[i],
            track.dof_confidence[i],
            track.joint_confidence[i],
            track.shares[i],
            track.depth_confidence[i],
        )
        for i in range(n)
    ]


# --------------------------------------------------------------------------- the JSON message


def test_message_names_every_joint_and_dof_with_units():
    pose = synthetic_pose(np.random.default_rng(0), t=12.5)
    msg = pose_message(pose, "left", sequence=7)
    assert msg["schema"] == SCHEMA and msg["side"] == "left" and msg["sequence"] == 7 and msg["timestamp_s"] == 12.5
    assert msg["units"] == {"length": "mm", "angle": "rad", "time": "s"}
    assert list(msg["joints"]) == list(cv.HD_JOINTS) and list(msg["dofs"]) == list(cv.DOF_NAMES[: cv.N_DOF])
    assert list(msg["shares"]) == list(MODALITIES)
    np.testing.assert_allclose(msg["joints"]["index_tip"], pose.joints[cv.HD_INDEX["index_tip"]], atol=5e-4)
    np.testing.assert_allclose(msg["dofs"]["ring_pip_flexion"], pose.dofs[cv.DOF_INDEX["ring_pip_flexion"]], atol=5e-7)


def _no_nan_literals(text: str) -> dict:
    def refuse(name):
        raise AssertionError(f"non-JSON literal {name} in the message")

    return json.loads(text, parse_constant=refuse)


def test_nan_becomes_null_and_back():
    pose = synthetic_pose(np.random.default_rng(1), nan=True)
    msg = _no_nan_literals(pose_json(pose, "right"))
    assert msg["joints"]["thumb_tip"] == [None, None, None]
    assert msg["dofs"][cv.DOF_NAMES[10]] is None
    assert all(v is None for v in msg["depth_confidence"].values())
    back, side = pose_from_message(json.dumps(msg))
    assert side == "right"
    tip = cv.HD_INDEX["thumb_tip"]
    assert np.isnan(back.joints[tip]).all() and np.isnan(back.dofs[10]) and np.isnan(back.depth_confidence).all()
    np.testing.assert_allclose(np.delete(back.joints, tip, 0), np.delete(pose.joints, tip, 0), atol=5e-4)


finite_or_nan = st.one_of(st.floats(-1e4, 1e4), st.just(float("nan")))


@settings(max_examples=40, deadline=None)
@given(
    hnp.arrays(float, (cv.N_HD_JOINTS, 3), elements=finite_or_nan),
    hnp.arrays(float, cv.N_DOF, elements=finite_or_nan),
    st.floats(0.0, 1e5),
)
def test_any_pose_is_strict_json_and_reads_back(joints, dofs, t):
    pose = FusedPose(
        t, dofs, joints, np.ones(cv.N_DOF), np.ones(cv.N_HD_JOINTS), np.array([1.0, 0.0, 0.0]), np.zeros(cv.N_HD_JOINTS)
    )
    back, _ = pose_from_message(_no_nan_literals(pose_json(pose, "right")))
    np.testing.assert_allclose(back.joints, joints, atol=5e-4, equal_nan=True)
    np.testing.assert_allclose(back.dofs, dofs, atol=5e-4, equal_nan=True)
    assert back.timestamp == t


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda m: m.update(schema="handfusion.pose/9"), "schema"),
        (lambda m: m["joints"].pop("wrist"), "'wrist'"),
        (lambda m: m["joints"].update(wrist=[1.0, 2.0]), "joints.wrist"),
        (lambda m: m["dofs"].update(global_tx="12"), "dofs.global_tx"),
        (lambda m: m.update(side="both"), "side"),
    ],
)
def test_a_malformed_message_names_what_is_wrong(change, words):
    msg = pose_message(synthetic_pose(np.random.default_rng(2)), "right")
    change(msg)
    with pytest.raises(ValueError, match=words):
        pose_from_message(msg)


# --------------------------------------------------------------------------- OSC


def test_osc_receiver_gets_exactly_the_sent_values():
    received = []
    dispatcher = Dispatcher()
    dispatcher.map("/handfusion/*", lambda address, *args: received.append((address, args)))
    server = BlockingOSCUDPServer(("127.0.0.1", 0), dispatcher)
    server.timeout = 5.0
    host, port = server.server_address
    rng = np.random.default_rng(3)
    poses = [synthetic_pose(rng, t=100.0 + k / 60.0, nan=(k == 1)) for k in range(3)]
    try:
        with OscPoseSender(host, port, side="left") as sender:
            for pose in poses:
                sender.send(pose)
                server.handle_request()  # one datagram: the whole bundle of this tick
        assert sender.sent == 3 and sender.dropped == 0
    finally:
        server.server_close()
    by_tick = [dict(received[k * 7 : (k + 1) * 7]) for k in range(3)]
    assert len(received) == 21
    for k, (pose, msgs) in enumerate(zip(poses, by_tick)):
        assert msgs["/handfusion/tick"] == (pose.timestamp, k)  # a float64 and the sequence number
        for address, values in (
            ("joints", pose.joints.reshape(-1)),
            ("dofs", pose.dofs),
            ("joint_confidence", pose.joint_confidence),
            ("dof_confidence", pose.dof_confidence),
            ("shares", pose.shares),
        ):
            np.testing.assert_array_equal(np.array(msgs[f"/handfusion/{address}"], np.float32), values.astype(np.float32))
        back, side = pose_from_message(msgs["/handfusion/pose"][0])
        assert side == "left" and json.loads(msgs["/handfusion/pose"][0])["sequence"] == k
        np.testing.assert_allclose(back.joints, pose.joints, atol=5e-4, equal_nan=True)


def test_osc_defaults_to_this_machine_and_rejects_a_bad_prefix():
    sender = OscPoseSender(port=9)
    assert sender.name == "osc://127.0.0.1:9"
    sender.close()
    with pytest.raises(ValueError, match="prefix"):
        OscPoseSender(port=9, prefix="handfusion/")


# --------------------------------------------------------------------------- WebSocket


def _collect(url: str, count: int, out: list, ready: threading.Event) -> None:
    with connect(url, open_timeout=5) as ws:
        ready.set()
        while len(out) < count:
            out.append(ws.recv(timeout=10))


def _wait(condition, timeout_s: float = 30.0) -> None:
    """Poll ``condition`` (state of the server's thread) until it holds; the timeout only guards against a hang."""
    end = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


def test_websocket_server_binds_localhost_and_broadcasts_every_pose_to_every_client():
    rng = np.random.default_rng(4)
    poses = [synthetic_pose(rng, t=k / 60.0) for k in range(60)]
    with WebSocketPoseServer(port=0, side="right", max_queue=len(poses)) as server:
        assert server.host == "127.0.0.1"
        received = [[], []]
        readies = [threading.Event(), threading.Event()]
        threads = [
            threading.Thread(target=_collect, args=(f"ws://127.0.0.1:{server.port}/", len(poses), out, ready))
            for out, ready in zip(received, readies)
        ]
        for thread in threads:
            thread.start()
        _wait(lambda: server.clients == 2)
        for pose in poses:
            server.send(pose)
        for thread in threads:
            thread.join(20)
    for out in received:
        assert len(out) == len(poses)
        for pose, text in zip(poses, out):
            back, side = pose_from_message(text)
            assert side == "right" and back.timestamp == pose.timestamp
            np.testing.assert_allclose(back.joints, pose.joints, atol=5e-4)
            np.testing.assert_allclose(back.shares, pose.shares, atol=5e-7)
    assert server.dropped == 0


@pytest.mark.parametrize(
    "origin, served",
    [
        (None, True),
        ("http://localhost:3000", True),
        ("https://127.0.0.1", True),
        ("http://[::1]:8080", True),
        ("https://app.example.org", True),
        ("https://evil.example", False),
        ("null", False),
        ("http://localhost.evil.example", False),
        ("http://127.0.0.1.evil.example:80", False),
    ],
)
def test_browser_pages_are_served_only_from_this_machine_or_an_allowed_origin(origin, served):
    with WebSocketPoseServer(port=0, origins=["https://APP.example.org/"]) as server:
        url = f"ws://127.0.0.1:{server.port}/"
        if served:
            with connect(url, origin=origin, open_timeout=5):
                _wait(lambda: server.clients == 1)
            assert server.refused == 0
        else:
            with pytest.raises(InvalidStatus, match="403"):
                connect(url, origin=origin, open_timeout=5)
            assert server.refused == 1 and server.clients == 0


@pytest.mark.parametrize(
    "path, headers, served",
    [
        ("/?token=s3cret", {}, True),
        ("/", {"Authorization": "Bearer s3cret"}, True),
        ("/", {}, False),
        ("/?token=s3cre", {}, False),
        ("/?token=", {}, False),
        ("/", {"Authorization": "Bearer wrong"}, False),
        ("/?other=s3cret", {}, False),
    ],
)
def test_with_a_token_only_clients_that_present_it_are_served(path, headers, served):
    pose = synthetic_pose(np.random.default_rng(6))
    with WebSocketPoseServer(port=0, token="s3cret") as server:
        url = f"ws://127.0.0.1:{server.port}{path}"
        if served:
            with connect(url, additional_headers=headers, open_timeout=5) as ws:
                _wait(lambda: server.clients == 1)
                server.send(pose)
                assert pose_from_message(ws.recv(timeout=10))[0].timestamp == pose.timestamp
            assert server.refused == 0
        else:
            with pytest.raises(InvalidStatus, match="401"):
                connect(url, additional_headers=headers, open_timeout=5)
            assert server.refused == 1 and server.clients == 0
    with pytest.raises(ValueError, match="empty token"):
        WebSocketPoseServer(port=0, token="")


def test_clients_beyond_the_bound_are_refused_until_one_leaves():
    with WebSocketPoseServer(port=0, max_clients=2) as server:
        url = f"ws://127.0.0.1:{server.port}/"
        with connect(url, open_timeout=5), connect(url, open_timeout=5) as leaving:
            _wait(lambda: server.clients == 2)
            with pytest.raises(InvalidStatus, match="503"):
                connect(url, open_timeout=5)
            assert server.refused == 1
            leaving.close()
            _wait(lambda: server.clients == 1)
            with connect(url, open_timeout=5):
                _wait(lambda: server.clients == 2)


def test_a_client_message_over_the_bound_closes_its_connection_only():
    pose = synthetic_pose(np.random.default_rng(7))
    with WebSocketPoseServer(port=0, max_message_bytes=1000) as server:
        url = f"ws://127.0.0.1:{server.port}/"
        with connect(url, open_timeout=5) as noisy, connect(url, open_timeout=5) as quiet:
            _wait(lambda: server.clients == 2)
            noisy.send("x" * 500)  # within the bound: ignored
            noisy.send("x" * 5000)
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    noisy.recv(timeout=10)
            assert closed.value.rcvd.code == CloseCode.MESSAGE_TOO_BIG
            _wait(lambda: server.clients == 1)
            server.send(pose)
            assert pose_from_message(quiet.recv(timeout=10))[0].timestamp == pose.timestamp


def _stalled_client(port: int) -> socket.socket:
    """A client that completes the handshake and then never reads (a tiny receive buffer)."""
    raw = socket.socket()
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    raw.connect(("127.0.0.1", port))
    raw.sendall(
        b"GET / HTTP/1.1\r\nHost: localhost\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    return raw


def _through_the_loop(server: WebSocketPoseServer, timeout_s: float = 30.0) -> None:
    """Wait until the server's event loop has run all that was handed to it so far (it runs them in order)."""
    done = threading.Event()
    server._loop.call_soon_threadsafe(done.set)
    assert done.wait(timeout_s), "the server's loop is stuck"


def test_a_stalled_client_loses_poses_but_never_blocks_send_nor_the_other_clients():
    rng = np.random.default_rng(5)
    pose = synthetic_pose(rng)
    with WebSocketPoseServer(port=0, max_queue=4) as server:
        raw = _stalled_client(server.port)
        latest = []
        with connect(f"ws://127.0.0.1:{server.port}") as ws:
            _wait(lambda: server.clients == 2)
            sent = 0
            # Send until the stalled client's buffers are full and its queue overflows, each pose
            # through the loop before the next (a tracker's pace: the healthy client keeps up).
            while server.dropped < 50 and sent < 20000:
                server.send(pose)
                _through_the_loop(server)
                sent += 1
                if sent % 20 == 0:
                    while True:  # the healthy client reads what it got
                        try:
                            latest.append(json.loads(ws.recv(timeout=0))["sequence"])
                        except TimeoutError:
                            break
            assert server.dropped >= 50, f"the stalled client never fell behind in {sent} poses"
            # send() never waits for the server's loop: with the loop held up, every send returns, and
            # those beyond max_pending are skipped.
            held, release = threading.Event(), threading.Event()
            server._loop.call_soon_threadsafe(lambda: held.set() or release.wait(60))
            assert held.wait(30)
            skipped = server.skipped
            for _ in range(server.max_pending + 10):
                server.send(pose)
            assert not release.is_set() and server.skipped == skipped + 10
            release.set()
            _through_the_loop(server)
            marker = synthetic_pose(rng, t=99.0)
            server.send(marker)
            while True:
                message = json.loads(ws.recv(timeout=10))
                if message["timestamp_s"] == 99.0:
                    break
            assert latest == sorted(latest)  # in order, never repeated
    assert not server._thread.is_alive()  # close() gave up on the stalled client's handshake
    raw.close()


def test_websocket_close_frees_the_port_and_later_sends_fail_loudly():
    server = WebSocketPoseServer(port=0)
    port = server.port
    with pytest.raises(OSError, match=str(port)):
        WebSocketPoseServer(port=port)  # the port is taken while it serves
    with connect(f"ws://127.0.0.1:{port}") as ws:
        _wait(lambda: server.clients == 1)
        server.close()
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=5)
        assert closed.value.rcvd.code == CloseCode.GOING_AWAY  # the server said why it went
    with pytest.raises(RuntimeError, match="closed"):
        server.send(synthetic_pose(np.random.default_rng(6)))
    WebSocketPoseServer(port=port).close()  # free again


# --------------------------------------------------------------------------- Fanout


class _Flaky:
    def __init__(self, fail_times: int):
        self.fail_times, self.got, self.closed = fail_times, [], False
        self.name = "flaky"

    def send(self, pose):
        if self.fail_times > 0:
            self.fail_times -= 1
            raise OSError("disk full")
        self.got.append(pose.timestamp)

    def close(self):
        self.closed = True
        raise OSError("cannot close")


class _Keeper:
    def __init__(self):
        self.got, self.closed = [], False

    def send(self, pose):
        self.got.append(pose.timestamp)

    def close(self):
        self.closed = True


def test_fanout_isolates_a_failing_sink_pauses_it_and_tries_again():
    now = [0.0]
    flaky, keeper = _Flaky(fail_times=4), _Keeper()
    fan = Fanout([flaky, keeper], max_failures=3, retry_s=5.0, clock=lambda: now[0])
    rng = np.random.default_rng(7)
    for k in range(6):  # three failures pause it: ticks 3-5 skip it
        fan.send(synthetic_pose(rng, t=float(k)))
        now[0] += 1.0
    assert keeper.got == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0] and flaky.got == [] and not fan.active(0)
    assert "paused for 5 s" in fan.issues[-1]
    now[0] = 8.0  # retried: its 4th failure doubles the pause
    fan.send(synthetic_pose(rng, t=8.0))
    assert "next try in 10 s" in fan.issues[-1] and flaky.got == []
    now[0] = 17.0
    fan.send(synthetic_pose(rng, t=17.0))  # still paused
    now[0] = 18.5
    fan.send(synthetic_pose(rng, t=18.5))  # retried and working again
    assert flaky.got == [18.5] and fan.active(0) and fan.issues[-1] == "sink flaky: working again"
    fan.close()
    assert flaky.closed and keeper.closed and "closing failed" in fan.issues[-1]


class _Viewer(_Keeper):
    """A sink that also takes the session metadata and the raw samples (as a viewer does)."""

    def __init__(self, fail_samples: bool = False):
        super().__init__()
        self.metadata, self.samples, self.fail_samples = None, [], fail_samples

    def start(self, metadata):
        self.metadata = metadata

    def send_samples(self, samples):
        if self.fail_samples:
            raise RuntimeError("no screen")
        self.samples += samples


def test_fanout_gives_metadata_and_samples_only_to_sinks_that_take_them():
    viewer, plain, broken = _Viewer(), _Keeper(), _Viewer(fail_samples=True)
    fan = Fanout([plain, viewer, broken], max_failures=2)
    fan.start({"side": "left"})
    fan.send_samples(["a", "b"])
    fan.send_samples([])  # nothing to pass on
    fan.send_samples(["c"])
    fan.send(synthetic_pose(np.random.default_rng(1), t=1.0))
    assert viewer.metadata == {"side": "left"} and viewer.samples == ["a", "b", "c"]
    assert plain.got == viewer.got == [1.0] and fan.sent == [1, 1, 0]  # the broken one is paused after two failures
    assert not fan.active(2) and "no screen" in fan.issues[0]


# --------------------------------------------------------------------------- CSV


def test_csv_header_names_columns_with_units():
    assert CSV_COLUMNS[0] == "timestamp_s"
    for column in (
        "wrist_x_mm",
        "pinky_tip_z_mm",
        "global_tx_mm",
        "global_rz_rad",
        "index_pip_flexion_rad",
        "thumb_tip_confidence",
        "pinky_dip_flexion_confidence",
        "share_imu",
        "depth_wrist_confidence",
    ):
        assert column in CSV_COLUMNS
    assert len(set(CSV_COLUMNS)) == len(CSV_COLUMNS) == 1 + 63 + 28 + 21 + 28 + 3 + 21


def _same_track(a: FusedTrack, b: FusedTrack) -> None:
    for field in ("timestamps", "dofs", "joints", "dof_confidence", "joint_confidence", "shares", "depth_confidence"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)


def test_csv_streamed_and_batch_round_trip_to_the_tracks_numbers(track, tmp_path):
    with CsvPoseWriter(tmp_path / "streamed.csv") as writer:
        for pose in poses_of(track):
            writer.send(pose)
    _same_track(read_csv(tmp_path / "streamed.csv"), track)
    _same_track(read_csv(write_csv(track, tmp_path / "batch.csv")), track)
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "batch.csv").read_bytes()


def test_csv_missing_values_are_empty_fields(tmp_path):
    pose = synthetic_pose(np.random.default_rng(8), nan=True)
    with CsvPoseWriter(tmp_path / "nan.csv") as writer:
        writer.send(pose)
    row = (tmp_path / "nan.csv").read_text().splitlines()[1].split(",")
    assert row[CSV_COLUMNS.index("thumb_tip_x_mm")] == "" and row[CSV_COLUMNS.index("depth_wrist_confidence")] == ""
    back = read_csv(tmp_path / "nan.csv")
    np.testing.assert_array_equal(back.joints[0], pose.joints)  # NaN where it was NaN


def test_csv_keeps_every_row_written_before_a_kill(tmp_path):
    path = tmp_path / "killed.csv"
    script = (
        "import os, signal, numpy as np\n"
        "from handfusion.fusion.poses import FusedPose\n"
        "from handfusion.sinks.files import CsvPoseWriter\n"
        f"w = CsvPoseWriter({str(path)!r})\n"
        "for k in range(25):\n"
        "    w.send(FusedPose(k / 60, np.full(28, k * 0.01), np.full((21, 3), float(k)), np.ones(28), np.ones(21),\n"
        "                     np.array([1.0, 0.0, 0.0]), np.ones(21)))\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    result = subprocess.run([sys.executable, "-c", script], cwd=os.getcwd(), capture_output=True, timeout=60)
    assert result.returncode == -9, result.stderr.decode()
    back = read_csv(path)
    assert len(back) == 25
    np.testing.assert_array_equal(back.joints[:, 0, 0], np.arange(25.0))


@pytest.mark.parametrize(
    "text, words",
    [
        ("timestamp_s,wrist_x_mm\n", "lacks column 'wrist_y_mm'"),
        (",".join(CSV_COLUMNS) + "\n" + ",".join(["1.0"] * len(CSV_COLUMNS)) + "\n" + "1.0,2.0\n", r":3: expected 165 fields"),
        (
            ",".join(CSV_COLUMNS) + "\n" + "0.5,abc" + ",1" * (len(CSV_COLUMNS) - 2) + "\n",
            r":2: column wrist_x_mm: not a number: 'abc'",
        ),
    ],
)
def test_a_bad_csv_names_file_line_and_column(tmp_path, text, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=words) as err:
        read_csv(path)
    assert str(path) in str(err.value)


# --------------------------------------------------------------------------- BVH


def _hd_from_bvh(motion) -> np.ndarray:
    """``(F, 21, 3)`` the H_D joints posed by the BVH file's own hierarchy (tips are end sites)."""
    pos = motion.positions()
    names = list(motion.names)
    index = [names.index(j) if j in names else names.index(f"{cv.FINGER_JOINTS[j.split('_')[0]][2]}_end") for j in cv.HD_JOINTS]
    return pos[:, index]


def test_bvh_of_a_tracked_session_poses_the_fused_dofs(track, tmp_path):
    model = track_model(track, "right")
    motion = read_bvh(write_bvh(track, tmp_path / "hand.bvh", model))
    assert motion.frame_time_s == pytest.approx(1.0 / 60.0, abs=1e-9) and len(motion.motion) == len(track)
    bvh_joints = _hd_from_bvh(motion)
    kinematic = np.linalg.norm(bvh_joints - forward_kinematics(track.dofs, model).joints, axis=-1)
    # The file holds the DOFs to 1e-6 deg and mm: its joints are the DOFs' joints to well below a micrometre.
    assert kinematic.max() < 1e-3
    # Against the fused joints the difference is what the BVH cannot hold: off-plane parts and the
    # depth's pull on each joint (docs/fusion.md).  Reported, not asserted: it is the tracker's.
    fused = np.linalg.norm(bvh_joints - track.joints, axis=-1)
    print(
        f"BVH vs forward_kinematics(dofs): max {kinematic.max():.2e} mm; vs fused joints: mean {fused.mean():.1f} mm, "
        f"max {fused.max():.1f} mm"
    )


def test_bvh_rest_pose_is_the_models_rest_pose(tmp_path):
    model = default_hand("left", 175.0, 80.0)
    still = FusedTrack(
        np.array([0.0, 0.1]),
        np.zeros((2, cv.N_DOF)),
        np.zeros((2, 21, 3)),
        np.zeros((2, cv.N_DOF)),
        np.zeros((2, 21)),
        np.zeros((2, 3)),
        np.zeros((2, 21)),
        {},
    )
    motion = read_bvh(write_bvh(still, tmp_path / "rest.bvh", model))
    np.testing.assert_array_equal(motion.motion, 0.0)  # all channels 0 ...
    np.testing.assert_allclose(_hd_from_bvh(motion)[0], model.rest_joints, atol=1e-5)  # ... is the rest pose
    assert motion.frame_time_s == pytest.approx(0.1)


@settings(max_examples=15, deadline=None)
@given(
    hnp.arrays(float, (4, len(cv.ARTICULATION)), elements=st.floats(0.0, 1.0)),
    st.sampled_from(cv.SIDES),
    hnp.arrays(float, 3, elements=st.floats(-3.0, 3.0)),
    st.integers(0, 3),
)
def test_bvh_round_trip_for_any_pose_either_hand(tmp_path_factory, unit, side, rotvec, missing):
    dofs = dofs_within_limits(unit, translation=[30.0, -40.0, 500.0], rotvec=rotvec)
    if missing:  # a tick without a pose repeats the last complete one
        dofs[missing, 12] = np.nan
    model = default_hand(side)
    tr = FusedTrack(
        np.arange(4) / 60.0,
        dofs,
        np.zeros((4, 21, 3)),
        np.zeros((4, cv.N_DOF)),
        np.zeros((4, 21)),
        np.zeros((4, 3)),
        np.zeros((4, 21)),
        {},
    )
    path = tmp_path_factory.mktemp("bvh") / "pose.bvh"
    joints = _hd_from_bvh(read_bvh(write_bvh(tr, path, model)))
    expected_dofs = dofs.copy()
    if missing:
        expected_dofs[missing] = dofs[missing - 1]
    np.testing.assert_allclose(joints, forward_kinematics(expected_dofs, model).joints, atol=1e-3)


def test_a_bad_bvh_names_file_and_line(track, tmp_path):
    good = write_bvh(track, tmp_path / "good.bvh").read_text().splitlines()
    motion_line = good.index("MOTION")
    cases = {
        "cut.bvh": (good[: motion_line + 5], "the header says"),
        "word.bvh": (good[:3] + ["BONE x"] + good[3:], r":4: unexpected 'BONE'"),
        "number.bvh": (
            good[: motion_line + 3]
            + [good[motion_line + 3].replace(good[motion_line + 3].split()[4], "x", 1)]
            + good[motion_line + 4 :],
            rf":{motion_line + 4}: frame 0: not a number",
        ),
        "empty.bvh": ([], r":1: a BVH file starts with HIERARCHY"),
    }
    for name, (lines, words) in cases.items():
        path = tmp_path / name
        path.write_text("\n".join(lines) + "\n")
        with pytest.raises(ValueError, match=words):
            read_bvh(path)


def test_track_model_takes_the_calibrated_lengths_and_knuckles():
    base = default_hand("left")
    lengths = np.array(base.phalange_lengths) * 1.1
    knuckles = np.array(base.rest_joints[cv.PALM_JOINTS[1:]]) + [2.0, -3.0, 1.0]
    empty = FusedTrack(
        np.zeros(0),
        np.zeros((0, cv.N_DOF)),
        np.zeros((0, 21, 3)),
        np.zeros((0, cv.N_DOF)),
        np.zeros((0, 21)),
        np.zeros((0, 3)),
        np.zeros((0, 21)),
        {},
    )
    assert track_model(empty, "left").side == "left"
    with_lengths = dataclasses.replace(empty, calibration=CalibrationState(lengths))
    np.testing.assert_allclose(track_model(with_lengths, "left").phalange_lengths, lengths)
    shaped = track_model(dataclasses.replace(empty, calibration=CalibrationState(lengths, knuckles)), "left")
    np.testing.assert_allclose(shaped.rest_joints[cv.PALM_JOINTS[1:]], knuckles, atol=1e-9)
    np.testing.assert_allclose(shaped.phalange_lengths, lengths)
