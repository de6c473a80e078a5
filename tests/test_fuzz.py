"""Fuzzing every input path with hypothesis: recordings (byte mutations), the tracker's push calls
(shapes, dtypes, NaN/inf, huge values, unknown segments, any time order) and the command line.

Each input gets a documented answer or a clear error, never another exception: a damaged recording
opens or is a ``RecordingError``; a caller's mistake in a push is a ``ValueError`` at the call, a sensor's
bad values only finite poses; a command line exits 0 or 2 with at most a one-line error.
"""

import contextlib
import io
import json
import math
import shutil
import tempfile
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from handfusion import conventions as cv
from handfusion.cli import main
from handfusion.fusion.options import CalibrationOptions, ImuOptions, TimingOptions, TrackerOptions
from handfusion.fusion.tracker import Tracker
from handfusion.io.recording import Recording, RecordingError, RecordingWriter, StreamSpec, read_recording
from handfusion.sensors.depth.estimator import DepthPose
from handfusion.sensors.glove.model import GloveModel
from handfusion.wearable import DEFAULT_PLACEMENTS, SEGMENTS


def fuzz(examples: int):
    """Hypothesis settings for a fuzzer: ``examples`` inputs, no deadline (a cold cache or a loaded machine)."""
    return settings(
        max_examples=examples, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
    )


# --------------------------------------------------------------------------- recordings


@cache
def _small_recording() -> tuple[bytes, dict]:
    """A 1 s recording of three small streams (flushed every 0.2 s): its bytes and what was written."""
    rng = np.random.default_rng(3)
    specs = [
        StreamSpec("glove", {"readings": ("float32", (4,))}, 60.0, {"readings": "pF"}),
        StreamSpec("imu/hand", {"gyro": ("float32", (3,)), "accel": ("float32", (3,))}, 100.0, {"gyro": "rad/s"}),
        StreamSpec("depth", {"depth": ("uint16", (6, 8)), "seen": ("bool", (2,))}, 30.0, {"depth": "depth_unit"}),
    ]
    data = {
        "glove": (np.arange(60) / 60, {"readings": rng.normal(50, 5, (60, 4))}),
        "imu/hand": (np.arange(100) / 100, {"gyro": rng.normal(0, 1, (100, 3)), "accel": rng.normal(0, 9, (100, 3))}),
        "depth": (np.arange(30) / 30, {"depth": rng.integers(0, 5000, (30, 6, 8)), "seen": rng.random((30, 2)) < 0.5}),
    }
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "small.mcap"
        with RecordingWriter(path, {"kind": "fuzz", "side": "right"}, specs, flush_interval_s=0.2) as w:
            for k in range(5):  # interleaved, 0.2 s of every stream at a time
                for name, (t, fields) in data.items():
                    sl = (t >= 0.2 * k) & (t < 0.2 * (k + 1))
                    w.write(name, t[sl], **{f: v[sl] for f, v in fields.items()})
        return path.read_bytes(), data


@st.composite
def mutated_recordings(draw) -> bytes:
    """The small recording with 1-6 bytes overwritten or flipped, or runs inserted, deleted, repeated,
    zeroed or cut off anywhere."""
    b = bytearray(_small_recording()[0])
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["set", "flip", "insert", "delete", "repeat", "cut", "zero"]))
        at = draw(st.integers(0, max(len(b) - 1, 0)))
        n = draw(st.integers(1, 64))
        if kind == "set" and b:
            b[at] = draw(st.integers(0, 255))
        elif kind == "flip" and b:
            b[at] ^= 1 << draw(st.integers(0, 7))
        elif kind == "insert":
            b[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "delete":
            del b[at : at + n]
        elif kind == "repeat":
            b[at:at] = b[at : at + n]
        elif kind == "cut":
            del b[at:]
        elif kind == "zero":
            b[at : at + n] = bytes(len(b[at : at + n]))
    return bytes(b)


def check_recording_bytes(path: Path, data: bytes) -> None:
    """``data`` written to ``path`` opens as a well-formed Recording (what the checksums let through is a
    prefix of what was written), or is a one-line ``RecordingError`` naming the file."""
    written = _small_recording()[1]
    path.write_bytes(data)
    try:
        result = read_recording(path)
    except RecordingError as exc:
        assert str(exc).startswith(str(path)) and "\n" not in str(exc)
        return
    assert isinstance(result, Recording)
    for name, stream in result.streams.items():
        n = len(stream.timestamps)
        for field, spec in stream.spec.fields.items():
            assert stream[field].shape == (n, *spec[1]) and stream[field].dtype == np.dtype(spec[0])
        if name in written and stream.spec.fields.keys() == written[name][1].keys():
            first = stream.timestamps[0] if n else None
            assert np.array_equal(stream.timestamps, written[name][0][:n]), (
                f"{name}: the {n} samples read (from {first} s; complete={result.complete}) are not the first {n} written"
            )


@pytest.fixture(scope="module")
def fuzz_file(tmp_path_factory) -> Path:
    """Where each fuzzed recording is written (one file, overwritten by every example)."""
    return tmp_path_factory.mktemp("recording_fuzz") / "fuzzed.mcap"


@fuzz(300)
@given(data=mutated_recordings())
def test_a_mutated_recording_opens_as_a_recording_or_is_a_recording_error(fuzz_file, data):
    check_recording_bytes(fuzz_file, data)


# --------------------------------------------------------------------------- the tracker's push calls

N_SENSORS = GloveModel.default().n_sensors
MOUNTINGS = {p.segment: np.eye(3) for p in DEFAULT_PLACEMENTS}
FUZZ_OPTIONS = TrackerOptions(
    timing=TimingOptions(output_hz=30.0),
    imu=ImuOptions(init_s=0.3),
    calibration=CalibrationOptions(imu_refit_s=1.0),
    keep_modalities=False,
)
wild = st.floats(allow_nan=True, allow_infinity=True)
good_times = st.one_of(
    st.floats(-0.5, 2.0), st.sampled_from([math.nan, math.inf, -math.inf, 1e12, -1e12, 1e300, 0.0]), st.integers(-2, 3)
)
bad_things = st.one_of(st.text(max_size=4), st.none(), st.just(object()), st.just({"t": 1.0}))


def _plausible(shape, centre, spread):
    return arrays(float, shape, elements=st.floats(centre - spread, centre + spread))


def _values(shape, centre=0.0, spread=1.0):
    """Mostly plausible readings, sometimes anything a float can be, in any dtype numpy turns into floats."""
    return st.one_of(
        _plausible(shape, centre, spread),
        arrays(float, shape, elements=wild),
        arrays(np.float32, shape, elements=st.floats(width=32)),
        arrays(np.int16, shape),
    )


@st.composite
def glove_call(draw):
    """``(well_formed, args)`` of a push_glove call."""
    if draw(st.integers(0, 9)) == 0:
        return False, (draw(bad_things), np.full(N_SENSORS, 50.0))
    if draw(st.integers(0, 9)) == 0:
        shape = draw(st.sampled_from([(N_SENSORS - 1,), (N_SENSORS, 2), (), (0,)]))
        return False, (draw(good_times), np.full(shape, 50.0))
    if draw(st.integers(0, 14)) == 0:
        return False, (draw(good_times), draw(st.sampled_from(["pF", None, ["a"] * N_SENSORS])))
    return True, (draw(good_times), draw(_values((N_SENSORS,), 50.0, 30.0)))


@st.composite
def imu_call(draw):
    k = draw(st.integers(1, 5))
    segment, ok = draw(st.sampled_from(SEGMENTS)), True
    if draw(st.integers(0, 12)) == 0:
        segment, ok = draw(st.text(max_size=8).filter(lambda s: s not in SEGMENTS)), False
    t = (
        draw(st.one_of(good_times, arrays(float, (k,), elements=st.floats(-0.5, 2.0))))
        if k == 1
        else draw(st.one_of(arrays(float, (k,), elements=st.floats(-0.5, 2.0)), arrays(float, (k,), elements=wild)))
    )
    vectors = [draw(_values((k, 3), 0.0, 20.0)) for _ in range(3)]
    if draw(st.integers(0, 10)) == 0:
        vectors[draw(st.integers(0, 2))] = np.zeros(draw(st.sampled_from([(k, 2), (k + 1, 3), (4,), (k, 3, 1)])))
        ok = False
    if draw(st.integers(0, 20)) == 0:
        t, ok = draw(bad_things), False
    return ok, (segment, t, *vectors)


@st.composite
def depth_call(draw):
    t = draw(good_times)
    roll = draw(st.integers(0, 11))
    if roll == 0:
        return False, (t, {"pose": draw(bad_things)})
    if roll == 1:
        return False, (t, {"pose": DepthPose(np.zeros((20, 3)), np.ones(21), True)})
    if roll == 2:  # a frame, but this tracker has no camera intrinsics
        return False, (t, {"depth": np.zeros((6, 8), np.uint16)})
    if roll == 3:
        return False, (t, {})
    joints = draw(st.one_of(_plausible((cv.N_HD_JOINTS, 3), 300.0, 300.0), arrays(float, (cv.N_HD_JOINTS, 3), elements=wild)))
    confidence = draw(_values((cv.N_HD_JOINTS,), 0.5, 0.6))
    return True, (t, {"pose": DepthPose(joints, confidence, draw(st.booleans()))})


def _check_poses(poses) -> None:
    for p in poses:
        for values in (p.joints, p.dofs, p.dof_confidence, p.joint_confidence, p.shares):
            assert np.all(np.isfinite(values))
        assert np.all((p.dof_confidence >= 0) & (p.dof_confidence <= 1))


#: Sequences of push calls, each ``(kind, (well_formed, args))``.
push_calls = st.lists(
    st.one_of(
        st.tuples(st.just("glove"), glove_call()),
        st.tuples(st.just("imu"), imu_call()),
        st.tuples(st.just("depth"), depth_call()),
    ),
    max_size=30,
)


def check_pushes(calls) -> int:
    """Push ``calls`` into a fresh tracker: a malformed call is a one-line ``ValueError``, a well-formed one
    returns finite poses, and so does ``finish``.  Returns the ticks fused."""
    tracker = Tracker(glove_model=GloveModel.default(), nominal_mountings=MOUNTINGS, options=FUZZ_OPTIONS)
    ticks = 0
    for kind, (well_formed, args) in calls:
        try:
            if kind == "glove":
                poses = tracker.push_glove(*args)
            elif kind == "imu":
                poses = tracker.push_imu(*args)
            else:
                poses = tracker.push_depth(args[0], **args[1])
        except ValueError as exc:
            assert not well_formed, f"{kind} push of well-formed arguments raised {exc!r}"
            assert str(exc) and "\n" not in str(exc)
            continue
        assert well_formed, f"{kind} push of malformed arguments was taken: {args!r}"
        _check_poses(poses)
        ticks += len(poses)
    final = tracker.finish()
    _check_poses(final)
    return ticks + len(final)


@pytest.mark.slow
@fuzz(150)
@given(calls=push_calls)
def test_any_push_gives_a_clear_value_error_or_finite_poses(calls):
    event(f"ticks fused: {min(check_pushes(calls), 30) // 10 * 10}+")


# --------------------------------------------------------------------------- the command line

#: Subcommands cheap enough to fuzz, with their options (None: a positional argument).  Never the
#: expensive ones (demo, train-*, evaluate-depth, evaluate without a target) nor the live ones.
COMMANDS = {
    "angles": [None, "-o", "--method", "--hand"],
    "info": [None],
    "simulate": ["-o", "--duration", "--scenario", "--seed", "--user", "--side", "--resolution", "--redon", "--quiet"],
    "table1": ["--sequences", "--frames", "--seed"],
    "benchmark-glove": [None, "--calibration-seconds", "--curve", "--json"],
    "evaluate-imu": [None, "--seed", "--anchor-s", "--calibration"],
    "evaluate": [None, "--json"],
    "estimate-depth": [None, "-o", "--intrinsics", "--depth-unit", "--hand"],
    "replay": [None, "--duration", "--speed"],
}
#: Small values first on the line, so an option the fuzzer leaves out does not default to a long run.
CHEAP_DEFAULTS = {"simulate": ("--duration", "0.1", "--resolution", "16x16"), "table1": ("--sequences", "1", "--frames", "3")}
FLAGS = {"--quiet", "--curve"}
FILES = (
    "garbage.mcap",
    "empty.npy",
    "joints.npy",
    "joints.csv",
    "bad.csv",
    "scenario.json",
    "bad.json",
    "folder",
    "missing.mcap",
    "small.mcap",
    "frame.png",
)
SAFE_FILES = {
    "estimate-depth": ("garbage.mcap", "bad.csv", "missing.mcap", "folder", "empty.npy"),
    "evaluate-imu": ("garbage.mcap", "missing.mcap", "folder", "joints.npy"),
    "evaluate": ("garbage.mcap", "missing.mcap", "bad.json"),
    "replay": ("garbage.mcap", "missing.mcap", "joints.csv"),
}
garbage_text = st.one_of(
    st.text(max_size=12),
    st.sampled_from(
        ["-1", "0", "nan", "inf", "-inf", "1e400", "1e-300", "", "99999999999999999999999", "3", "0.5", "x", "--", "-"]
    ),
)


def _value(command: str, option, draw) -> str:
    """A value for ``option`` of ``command``: a file of the fuzz folder, or garbage, but never an expensive run."""
    if option is None or option in ("-o", "--json", "--calibration"):
        return draw(st.sampled_from(SAFE_FILES.get(command, FILES) + ("out.csv", "out/x.npz", "/proc/nope/out.json")))
    if option == "--duration":  # a valid duration stays tiny: a fuzzer must not simulate an hour
        return draw(st.one_of(st.sampled_from(["0.1", "0.25", "-1", "0", "nan", "inf", "1e400", "x"]), st.text(max_size=4)))
    if option in ("--sequences", "--frames"):
        return draw(st.sampled_from(["1", "2", "3", "0", "-2", "1.5", "x", "", "1e3"]))
    if option == "--resolution":
        return draw(st.sampled_from(["16x16", "32x24", "0x0", "5000x16", "16x", "axb", "16x16x16", "-16x16", ""]))
    if option == "--scenario":
        return draw(st.sampled_from(["visible", "mixed", "nope", "scenario.json", "bad.json", "folder", "missing.json"]))
    if option == "--speed":
        return draw(st.sampled_from(["1000", "0", "-1", "x"]))
    return draw(garbage_text)


@st.composite
def argv(draw):
    command = draw(st.sampled_from(sorted(COMMANDS)))
    options = COMMANDS[command]
    args = [command, *CHEAP_DEFAULTS.get(command, ())]  # later fuzzed values of these options override them
    if command == "evaluate":  # without a target it runs the whole default benchmark
        args.append(draw(st.sampled_from(SAFE_FILES["evaluate"])))
        options = options[1:]
    for option in draw(st.lists(st.sampled_from(options), max_size=6)):
        if option is not None:
            args.append(option)
        if option not in FLAGS:
            args.append(_value(command, option, draw))
    if draw(st.integers(0, 15)) == 0:
        args.insert(draw(st.integers(0, len(args))), draw(st.sampled_from(["-h", "--nope", "--help", "-x"])))
    return args


def make_fuzz_folder(d: Path) -> Path:
    """Fill ``d`` with files for the commands to trip over."""
    (d / "garbage.mcap").write_bytes(bytes(range(256)) * 4)
    (d / "empty.npy").write_bytes(b"")
    np.save(d / "joints.npy", np.random.default_rng(0).normal(0, 50, (3, 21, 3)))
    (d / "joints.csv").write_text("\n".join(",".join(["1.5"] * 63) for _ in range(2)))
    (d / "bad.csv").write_text("a,b,c\n1,2\n,,nan\n")
    (d / "scenario.json").write_text(json.dumps({"periods": [{"kind": "visible", "duration_s": 0.1}]}))
    (d / "bad.json").write_text("{not json")
    (d / "folder").mkdir()
    (d / "frame.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(40))
    (d / "small.mcap").write_bytes(_small_recording()[0])
    return d


def check_argv(folder: Path, args: list[str]) -> int:
    """``handfusion ARGS`` in a fresh copy of ``folder`` exits 0 or 2, without a traceback, and an error
    of its own (not argparse's usage) is one line.  Returns the exit code."""
    out, err = io.StringIO(), io.StringIO()
    with tempfile.TemporaryDirectory() as d:  # a fresh copy: what one command writes is not the next one's input
        work = shutil.copytree(folder, Path(d) / "work")
        with contextlib.chdir(work), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(args)
            except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
                code = exc.code
    assert code in (0, 2), f"{args}: exit code {code!r}; stderr {err.getvalue()[-500:]!r}"
    assert "Traceback" not in err.getvalue()
    if code == 2 and not err.getvalue().startswith("usage:"):
        assert err.getvalue().strip().count("\n") == 0, f"{args}: {err.getvalue()!r}"
    return code


@pytest.fixture(scope="module")
def fuzz_folder(tmp_path_factory):
    return make_fuzz_folder(tmp_path_factory.mktemp("cli_fuzz"))


@pytest.mark.slow
@fuzz(150)
@given(args=argv())
def test_the_command_line_exits_0_or_2_without_a_traceback(fuzz_folder, args):
    check_argv(fuzz_folder, args)
