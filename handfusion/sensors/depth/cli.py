"""``handfusion train-depth | calibrate-depth | export-depth | estimate-depth | evaluate-real``: register with :func:`add_commands`.

``evaluate-depth`` (held-out simulated users, with labels) is the evaluation room's: :mod:`handfusion.eval.depth_benchmark`.

Errors in what the user gave (files, values) end, through ``handfusion.arguments.run_command``, in a
one-line message naming the file and exit code 2.  Torch is imported only when a command runs.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ...arguments import positive_float, positive_int
from ...errors import InputError


def _intrinsics(text: str) -> tuple[float, float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or not (values[0] > 0 and values[1] > 0):
        raise argparse.ArgumentTypeError(f"expected fx,fy,cx,cy in pixels such as 476.0,476.0,313.7,242.8, got {text!r}")
    return values  # type: ignore[return-value]


#: ``--weights``' help; the names are :data:`.runtime.SHIPPED_MODELS`'.
WEIGHTS_HELP = (
    "weights file, or one shipped model: default (SR300/SR305 frames) or mixed-cameras (docs/training.md); "
    "without it, both in turn: on SR300/SR305 frames the default network first, on other cameras mixed-cameras first"
)


def weights_argument(text: str) -> Path:
    """``--weights``' argparse type: a weights file or a shipped model's name, as a path."""
    from .runtime import weights_file

    return weights_file(text)


def _levels(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive feature counts such as 64,96,96, got {text!r}")
    return values


def _cmd_train(args) -> int:
    from dataclasses import replace

    from .training import TrainConfig, train

    config = TrainConfig(
        steps=args.steps,
        budget_minutes=args.minutes,
        batch=args.batch,
        lr=args.lr,
        seed=args.seed,
        cameras=args.cameras,
        backgrounds=args.backgrounds,
        background_unit_mm=args.background_unit,
        init=None if args.init is None else str(args.init),
    )
    if args.data and (args.cameras != "sr305" or args.backgrounds):
        raise InputError(
            "--cameras and --backgrounds shape generated frames; --data trains on prepared ones (made with the default scene)"
        )
    if args.backgrounds:  # every frame read now: a bad folder or file ends here, in one line
        from .synth.backgrounds import _backgrounds

        try:
            scene = config.scene()
            _backgrounds(scene.backgrounds, float(scene.background_unit_mm))
        except ValueError as exc:
            raise InputError(str(exc)) from None
    shape = {k: v for k, v in (("stacks", args.stacks), ("width", args.width), ("levels", args.levels)) if v is not None}
    if shape:  # a resumed run keeps its checkpoint's network whatever is asked here
        try:
            config = replace(config, net=replace(config.net, **shape))
        except ValueError as exc:  # a shape the network cannot have
            raise InputError(str(exc)) from None
    frames = None
    if args.data:
        from .prepared_frames import FrameShards

        frames = FrameShards(args.data)
        config = replace(config, seed=frames.seed, jitter_mm=frames.jitter_mm)  # what the frames were made with
    out = Path(args.output) if args.output else Path(__file__).with_name("default_depth_model.pt")
    workdir = Path(args.workdir)

    def log(text):
        print(text, flush=True)
        with open(workdir / "train.log", "a") as f:
            f.write(text + "\n")

    workdir.mkdir(parents=True, exist_ok=True)
    if args.init and not args.resume:  # a missing, foreign or differently shaped file ends here, in one line
        from .network import DenseRegressionNet
        from .training import init_weights

        try:
            init_weights(DenseRegressionNet(config.net), config, args.init)
        except (OSError, ValueError) as exc:
            raise InputError(str(exc)) from None
    train(
        config,
        workdir,
        out,
        resume=args.resume,
        progress=not args.quiet,
        calibrate_frames=args.calibrate_frames,
        log=log,
        frames=frames,
        workers=args.workers,
        threads=args.threads,
        refiner_frames=args.refiner_frames,
    )
    return 0


def _cmd_calibrate(args) -> int:
    from .estimator import DEFAULT_WEIGHTS
    from .training import fit_refiner_and_confidence

    weights = Path(args.weights) if args.weights else DEFAULT_WEIGHTS
    fit_refiner_and_confidence(
        weights,
        args.refiner_frames,
        args.calibrate_frames,
        args.workers or os.cpu_count() or 1,
        progress=not args.quiet,
        log=lambda text: print(text, flush=True),
        cameras=args.cameras,
    )
    refitted = [
        name for name, frames in (("pose refiner", args.refiner_frames), ("confidence", args.calibrate_frames)) if frames > 0
    ]
    print(f"{weights}: {' and '.join(refitted) + ' rewritten' if refitted else 'nothing to refit (both frame counts 0)'}")
    return 0


def _cmd_export(args) -> int:
    from .estimator import DEFAULT_WEIGHTS, DepthPoseEstimator
    from .network import export_onnx

    weights = Path(args.weights) if args.weights else DEFAULT_WEIGHTS
    est = DepthPoseEstimator.load(weights)
    out = export_onnx(est.model, weights.with_suffix(".onnx"))
    backend = DepthPoseEstimator.load(weights).backend
    print(f"{weights} -> {out} (the estimator now runs it with {backend})")
    return 0


def _cmd_eval_real(args) -> int:
    from .eval_real import run_eval_real_command

    return run_eval_real_command(args)


def add_commands(subparsers) -> None:
    """Register ``train-depth``, ``calibrate-depth``, ``export-depth``, ``estimate-depth`` and ``evaluate-real``
    on an argparse ``subparsers``."""
    p = subparsers.add_parser("train-depth", help="train the depth hand-pose network on simulated frames")
    p.add_argument("-o", "--output", help="weights file to write (default: the package's shipped model)")
    p.add_argument("--workdir", default="depth_training", help="folder for checkpoints and the log (default ./depth_training)")
    p.add_argument("--resume", action="store_true", help="continue from WORKDIR/checkpoint.pt")
    # The defaults are TrainConfig's and refine.DEFAULT_FRAMES (not imported here: those modules import
    # torch and scipy, and every command parses these arguments); a test checks they agree.
    p.add_argument(
        "--minutes",
        type=positive_float,
        default=105.0,
        help="wall-clock budget of the network's training (default 105; the refiner's fit follows)",
    )
    p.add_argument("--steps", type=positive_int, default=200000, help="at most this many steps (default 200000)")
    p.add_argument("--batch", type=positive_int, default=32)
    p.add_argument("--lr", type=positive_float, default=2e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--data",
        metavar="DIR",
        help="train on the frames prepared by depth-dataset in DIR (their seed) instead of generating them",
    )
    p.add_argument(
        "--cameras",
        choices=("sr305", "random", "mixed"),
        default="sr305",
        help="training cameras: sr305 (SR300/SR305, the shipped model's data; default), random (a "
        "randomised real camera, viewpoint and held object per frame, docs/training.md) or mixed (half each)",
    )
    p.add_argument(
        "--init",
        metavar="WEIGHTS",
        type=weights_argument,
        help="start from this trained network's weights (same network shape; a fine-tune: give a lower --lr): "
        "a weights file, a runtime file with its ONNX export beside it, or a shipped model's name",
    )
    p.add_argument(
        "--backgrounds",
        metavar="DIR",
        help="16-bit depth PNGs under DIR whose hand-free parts are put behind the simulated hands in half the frames",
    )
    p.add_argument(
        "--background-unit",
        type=positive_float,
        default=0.125,
        metavar="MM",
        help="mm per count of the --backgrounds PNGs (default 0.125, RealSense SR30x)",
    )
    p.add_argument(
        "--workers",
        type=int,
        help="processes generating frames beside the training (default: 1 when the machine has a second core, else 0)",
    )
    p.add_argument(
        "--threads",
        type=positive_int,
        default=os.cpu_count() or 1,
        help="torch threads of the training (default: the machine's cores)",
    )
    p.add_argument("--calibrate-frames", type=int, default=400, help="frames to calibrate the confidence on (default 400)")
    p.add_argument(
        "--refiner-frames",
        type=int,
        default=40000,
        help="frames to fit the pose refiner on (default 40000: 11 min on 2 cores; 0: none)",
    )
    # The network's shape (default: the shipped network's, TrainConfig.net); a resumed run keeps its own.
    p.add_argument("--stacks", type=positive_int, help="hourglasses in sequence, each supervised")
    p.add_argument("--width", type=positive_int, help="features at the output resolution")
    p.add_argument(
        "--levels",
        type=_levels,
        help="features of each hourglass level below the output resolution, comma-separated (e.g. 64,96,96)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_train)

    p = subparsers.add_parser(
        "calibrate-depth",
        help="fit the pose refiner and calibrate the confidence of a trained depth "
        "network on simulated frames (rewrites its weights file)",
    )
    p.add_argument("--weights", type=weights_argument, help=WEIGHTS_HELP)
    # As many frames as the shipped refiner's: refitting the shipped weights (the default file) keeps them as good.
    p.add_argument(
        "--refiner-frames",
        type=int,
        default=100000,
        help="frames to fit the pose refiner on (default 100000, as the shipped one: 32 min on 2 cores; "
        "0: keep the file's refiner)",
    )
    p.add_argument("--calibrate-frames", type=int, default=400, help="frames to calibrate the confidence on (default 400)")
    p.add_argument("--workers", type=positive_int, help="processes estimating the frames (default: the machine's cores)")
    p.add_argument(
        "--cameras",
        choices=("sr305", "random", "mixed"),
        default="sr305",
        help="the frames to fit on (default sr305; random or mixed for a network trained with those --cameras)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    # A weights file that is not a depth model raises ModelFileError; its parts' own checks, ValueError.
    p.set_defaults(run=_cmd_calibrate, input_errors=(ValueError,))

    p = subparsers.add_parser("export-depth", help="export a trained depth network for ONNX Runtime (WEIGHTS.onnx beside it)")
    p.add_argument("--weights", type=weights_argument, help=WEIGHTS_HELP)
    p.set_defaults(run=_cmd_export, input_errors=(ValueError,))

    p = subparsers.add_parser("estimate-depth", help="hand pose (21 joints, mm) and confidence from depth frames")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="a recording (.mcap) or 16-bit depth PNGs")
    p.add_argument("-o", "--output", required=True, help="output .npz: joints, confidence, hand_found, frames")
    p.add_argument("--intrinsics", type=_intrinsics, help="fx,fy,cx,cy of the PNGs (default: SR305, 476.007 px)")
    p.add_argument("--depth-unit", type=positive_float, help="mm per depth count of the PNGs (default 0.125)")
    p.add_argument("--overlay", help="folder for one PNG per frame with the skeleton drawn on the depth")
    p.add_argument("--weights", type=weights_argument, help=WEIGHTS_HELP)
    p.add_argument("--no-tracking", action="store_true", help="localise every frame afresh (no previous-pose prior)")
    p.add_argument("--hand", choices=("right", "left"), help="the hand in view (default: a recording's, else right)")
    p.add_argument("--no-fit", action="store_true", help="the network's joints as they are (no sphere-mesh fit to the depth)")
    p.set_defaults(run=run_estimate_command, input_errors=(ValueError,))

    p = subparsers.add_parser(
        "evaluate-real",
        help="found rate, model-fit E3D/E2D, joints on the surface, bone lengths and "
        "gestures on real depth frames without labels",
    )
    p.add_argument(
        "inputs", nargs="+", metavar="FRAME", help="16-bit depth PNGs (SR305-style folders: annotations.txt beside them is read)"
    )
    p.add_argument("--intrinsics", type=_intrinsics, help="fx,fy,cx,cy of the PNGs (default: SR305, 476.007 px)")
    p.add_argument("--depth-unit", type=positive_float, help="mm per depth count of the PNGs (default 0.125)")
    p.add_argument("--hand", choices=("right", "left"), help="the hand in view (default: the annotation's, else right)")
    p.add_argument("--json", help="write the figures and per-frame results to this JSON file")
    p.add_argument("--overlay", help="folder for one PNG per frame: the fitted model's silhouette and the skeleton on the depth")
    p.add_argument("--weights", type=weights_argument, help=WEIGHTS_HELP)
    p.add_argument("--no-tracking", action="store_true", help="localise every frame afresh (no previous-pose prior)")
    p.add_argument(
        "--no-calibration",
        action="store_true",
        help="fit the template hand scaled per frame, not each sequence's shape calibrated from the network's joints",
    )
    p.set_defaults(run=_cmd_eval_real, input_errors=(ValueError,))


def main(argv=None) -> int:
    """Run one of these commands standalone (``python -m handfusion.sensors.depth.cli``)."""
    parser = argparse.ArgumentParser(prog="handfusion")
    add_commands(parser.add_subparsers(dest="command", required=True))
    from ...arguments import run_command  # the command line's one mapping of errors to messages and exit codes

    return run_command(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())


# --------------------------------------------------------------------------- the estimate-depth command


def run_estimate_command(args) -> int:
    """``handfusion estimate-depth``: see :func:`add_commands`."""
    from collections import Counter

    import numpy as np

    from .cascade import load_estimator
    from .files import load_inputs, overlay_image

    inputs = load_inputs(args.inputs, args.intrinsics, args.depth_unit)
    if inputs.note:
        print(f"note: {inputs.note}", file=sys.stderr)
    est = load_estimator(args.weights)
    out = Path(args.output)
    overlay = Path(args.overlay) if args.overlay else None
    try:
        if overlay is not None:
            overlay.mkdir(parents=True, exist_ok=True)
        seq = est.estimate_batch(
            inputs.frames,
            inputs.intrinsics,
            inputs.depth_unit_mm,
            tracking=not args.no_tracking,
            progress=sys.stderr.isatty(),
            side=args.hand or inputs.side,
            fit_model=False if getattr(args, "no_fit", False) else None,
        )
        with open(out, "wb") as f:  # exactly this path (np.savez would append .npz to a bare name)
            np.savez(
                f,
                joints=seq.joints,
                confidence=seq.confidence,
                hand_found=seq.hand_found,
                frames=np.array(inputs.names),
                timings_ms=seq.timings_ms,
            )
        if overlay is not None:
            for i, name in enumerate(inputs.names):
                depth_mm = inputs.frames[i].astype(np.float32) * np.float32(inputs.depth_unit_mm)
                im = overlay_image(depth_mm, inputs.intrinsics, seq.joints[i], seq.confidence[i], bool(seq.hand_found[i]))
                im.save(overlay / _overlay_name(name))
    except OSError as exc:
        raise InputError(f"{exc.filename or out}: cannot write ({exc.strerror})") from None
    missed = Counter(r for r, found in zip(seq.reasons, seq.hand_found) if not found)
    if missed:
        print("no hand: " + "; ".join(f"{why} ({k} frames)" for why, k in missed.most_common()))
    n = len(inputs.names)
    print(f"{n} frames -> {out} (hand found in {int(seq.hand_found.sum())}; mean {np.nanmean(seq.timings_ms):.1f} ms per frame)")
    return 0


def _overlay_name(frame_name: str) -> str:
    """``seq/30.png`` -> ``seq_30.png``; ``rec.mcap#00012`` -> ``rec_00012.png``."""
    if "#" in frame_name:
        rec, index = frame_name.rsplit("#", 1)
        return f"{Path(rec).stem}_{index}.png"
    p = Path(frame_name)
    return f"{p.parent.name}_{p.stem}.png" if p.parent.name else f"{p.stem}.png"
