"""The real SR305 frames' edge holes and flat-patch noise, beside the structured-light model's, by the same statistics.

Per row of each frame: every pair of valid pixels at most 40 px apart whose depths differ by more
than 40 mm is a depth edge; the invalid run between them is counted, by the side the nearer
(foreground) pixel is on, and fitted as ``run = k * fx (1/z_f - 1/z_b) + c`` (the projector's
shadow grows with the disparity jump, ``k`` is then the baseline in mm).  Flat patches: 5x5 windows
of valid pixels spanning under 15 mm, a plane fitted, the residual sd by depth.  The simulated
frames are the default hand (open, palm to the camera, random tilts) at 400-700 mm in front of a
torso-sized box and a wall, rendered at the SR305's intrinsics and captured with
``StructuredLightNoise()`` (its defaults, fitted to these frames: docs/cameras.md).  Small steps:
per depth bin, the share of steps of 5-10 / 10-20 / 20-40 mm between consecutive valid pixels of a
row with no invalid pixel between (the model erodes every step above 10 mm at any range).  Never asserts.

    python benchmarks/sr305_depth_edges.py [DIR]     # DIR: SR305 sequences of PNGs (default ../shared/data/sr305_depth)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from handfusion.camera import SR305 as _SR305_MODEL

SR305 = _SR305_MODEL.intrinsics

JUMP_MM, MAX_RUN_PX = 40.0, 40


def neighbour_pairs(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row, every pair of consecutive valid pixels at most ``MAX_RUN_PX`` apart: ``(run, z_a,
    z_b)``, the invalid run between them (px) and their depths (mm), the left pixel's first."""
    v, u = np.nonzero(z > 0)  # row by row, left to right
    same_row = v[1:] == v[:-1]
    run = u[1:] - u[:-1] - 1
    keep = same_row & (run <= MAX_RUN_PX)
    return run[keep], z[v[:-1], u[:-1]][keep], z[v[1:], u[1:]][keep]


def edge_runs(z: np.ndarray, fx: float) -> np.ndarray:
    """``(n, 3)``: invalid run (px), disparity jump per mm of baseline ``fx (1/z_f - 1/z_b)``, foreground-on-the-left flag."""
    run, za, zb = neighbour_pairs(z)
    keep = np.abs(za - zb) > JUMP_MM
    zf, zk = np.minimum(za, zb)[keep], np.maximum(za, zb)[keep]
    return np.stack([run[keep], fx * (1.0 / zf - 1.0 / zk), (za < zb)[keep]], -1)


def neighbour_steps(z: np.ndarray) -> np.ndarray:
    """``(n, 3)``: :func:`neighbour_pairs` as the invalid run (px), the depth step (mm) and the nearer depth (mm)."""
    run, za, zb = neighbour_pairs(z)
    return np.stack([run, np.abs(za - zb), np.minimum(za, zb)], -1)


#: Depth steps (mm) and depths (mm) of the edge-threshold table: whether a small step erodes, by range.
STEP_BINS_MM = ((5, 10), (10, 20), (20, 40))
DEPTH_BINS_MM = ((300, 550), (550, 700), (700, 900), (900, 1300))


def flat_patches(z: np.ndarray) -> np.ndarray:
    """``(n, 2)``: mean depth and plane-fit residual sd (mm) of flat 5x5 patches on a 5 px grid."""
    h, w = z.shape
    v0, u0 = np.meshgrid(np.arange(2, h - 2, 5), np.arange(2, w - 2, 5), indexing="ij")
    off = np.arange(-2, 3)
    p = z[v0[..., None, None] + off[:, None], u0[..., None, None] + off[None, :]].reshape(-1, 25)
    ok = (p > 0).all(1) & (p.max(1) - p.min(1) < 15.0)
    p = p[ok]
    a = np.c_[np.ones(25), np.repeat(off, 5), np.tile(off, 5)]
    coef = np.linalg.lstsq(a, p.T, rcond=None)[0]
    r = p - (a @ coef).T
    return np.stack([p.mean(1), r.std(1, ddof=3)], -1)


def report(name: str, frames) -> None:
    fx = SR305.fx
    runs = np.concatenate([edge_runs(z, fx) for z in frames])
    flat = np.concatenate([flat_patches(z) for z in frames])
    print(
        f"{name}: {len(frames)} frames, {len(runs)} depth edges > {JUMP_MM:g} mm, {int((runs[:, 0] == 0).sum())} without a hole"
    )
    for side, label in ((1, "foreground left, holes right of it"), (0, "foreground right, holes left of it")):
        s = runs[runs[:, 2] == side]
        if len(s) < 5:
            print(f"  {label}: {len(s)} edges")
            continue
        k, c = np.linalg.lstsq(np.c_[s[:, 1], np.ones(len(s))], s[:, 0], rcond=None)[0]
        print(f"  {label}: n {len(s)}, run median {np.median(s[:, 0]):.1f} px, fit run = {k:.1f} mm * fx(1/zf-1/zb) + {c:.1f} px")
    steps = np.concatenate([neighbour_steps(z) for z in frames])
    for zlo, zhi in DEPTH_BINS_MM:  # the model erodes above a fixed step (edge_threshold_mm), whatever the range
        cells = []
        for lo, hi in STEP_BINS_MM:
            m = (steps[:, 1] >= lo) & (steps[:, 1] < hi) & (steps[:, 2] >= zlo) & (steps[:, 2] < zhi)
            cells.append(
                f"{lo}-{hi} mm {np.mean(steps[m, 0] == 0):.2f} (n {int(m.sum())})" if m.sum() >= 20 else f"{lo}-{hi} mm -"
            )
        print(f"  steps at {zlo}-{zhi} mm without a hole: " + ", ".join(cells))
    for lo, hi in ((400, 550), (550, 650), (650, 750), (750, 900), (900, 1100)):
        m = (flat[:, 0] >= lo) & (flat[:, 0] < hi)
        if m.sum() >= 10:
            print(f"  flat patches {lo}-{hi} mm: n {int(m.sum())}, residual sd median {np.median(flat[m, 1]):.3f} mm")


def real_frames(folder: Path):
    from PIL import Image

    files = sorted(folder.glob("*/*.png"))
    return [np.asarray(Image.open(f)).astype(float) * SR305.depth_unit_mm for f in files]


def simulated_frames(n: int = 19, seed: int = 0):
    from handfusion import conventions as cv
    from handfusion.hand.kinematics import forward_kinematics
    from handfusion.hand.model import default_hand
    from handfusion.hand.rotations import matrix_from_rotvec, rotvec_from_matrix
    from handfusion.sim import depth as D
    from handfusion.sim.motion import GESTURES, PALM_TO_CAMERA

    rng = np.random.default_rng(seed)
    model = default_hand("right")
    noise = D.StructuredLightNoise()
    out = []
    for _ in range(n):
        dofs = np.zeros(cv.N_DOF)
        dofs[cv.ARTICULATION] = GESTURES["spread"]
        tilt = matrix_from_rotvec(rng.normal(0.0, 0.3, 3))
        dofs[cv.GLOBAL_ROTATION] = rotvec_from_matrix(tilt @ PALM_TO_CAMERA)
        kin = forward_kinematics(dofs, model)
        z = rng.uniform(400.0, 700.0)
        centres = kin.centres - kin.centres.mean(0) + [rng.normal(0, 40), rng.normal(0, 30), z]
        torso = D.Occluder.box([rng.normal(0, 60), 120.0, z + rng.uniform(150, 300) + 100], (200.0, 300.0, 100.0))
        wall = D.Occluder.plane([0.0, 0.0, 1300.0], [0.0, 0.0, -1.0])
        exact = D.render(centres, model, SR305, [torso, wall], forearm_length_mm=300.0).depth_mm
        out.append(D.to_depth_mm(D.capture(exact, SR305, rng, noise), SR305).astype(float))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "folder", nargs="?", default=str(Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "sr305_depth")
    )
    args = parser.parse_args(argv)
    folder = Path(args.folder)
    if folder.is_dir():
        report(f"real SR305 ({folder})", real_frames(folder))
    else:
        print(f"{folder}: no SR305 frames here; the simulated ones only")
    report("simulated, StructuredLightNoise() at the SR305's intrinsics", simulated_frames())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
