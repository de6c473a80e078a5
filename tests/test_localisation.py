"""Hand localisation in scenes where the closest blob is not the hand (issue 23): the localiser's
candidates, the external prior, the crop source, a second hand, the working range."""

from __future__ import annotations

import numpy as np
import pytest

from handfusion import conventions as cv
from handfusion.camera import KINECT_V2, SR300
from handfusion.sensors.depth.crop import CropPrior, LocaliserConfig, locate_hand, locate_hands, settle_near
from handfusion.sim.depth import DepthNoise, capture, render
from handfusion.sim.depth.hard_scenes import CASES, hard_scenes

#: A crop centre this close to the true palm centre puts the whole hand in the 250 mm cube.
HIT_MM = 40.0
#: Centres the estimator gives a first network pass from scratch before the less likely ones (it
#: tries up to DepthPoseEstimator.max_candidates while none is confident).
BUDGET = 3


def _mm(frame) -> np.ndarray:
    return frame.depth.astype(np.float32) * np.float32(frame.intrinsics.depth_unit_mm)


def _ranked(blobs) -> list[np.ndarray]:
    return [c for _, c in sorted(((s, c) for b in blobs for c, s in zip(b.candidates, b.scores)), key=lambda x: -x[0])]


@pytest.fixture(scope="module")
def scenes():
    return {case: hard_scenes(case, 8, seed=0) for case in CASES}  # the benchmark's first frames


def test_hard_scenes_show_what_they_say(scenes):
    """Independent checks of the scenes themselves: in 'body_closer' something nearer than the palm is
    seen; in the egocentric cases the arm reaches the image border; 'two_hands' has two palms apart."""
    for f in scenes["body_closer"]:
        d = _mm(f)
        assert np.percentile(d[d > 0], 5) < f.palm[2] - 40.0
    for case in ("egocentric", "held_object"):
        for f in scenes[case]:
            d = _mm(f)
            border = np.concatenate([d[-1], d[:, 0], d[:, -1]])
            assert np.any((border > 0) & (border < f.palm[2] + 60.0)), case  # the forearm leaves the image
    for f in scenes["two_hands"]:
        assert np.linalg.norm(f.other_palm - f.palm) > 150.0
    for f in scenes["third_person"]:
        assert 1150.0 < f.palm[2] < 1850.0 and f.intrinsics.shape == (424, 512)


@pytest.mark.parametrize("case", CASES)
def test_the_hand_is_among_the_candidates_the_estimator_tries(scenes, case):
    """In most frames of every case one of the first BUDGET ranked centres lies within HIT_MM of the
    palm (of either hand when two are in view); the closest-blob rule missed most of these (the
    benchmark prints both)."""
    hits = []
    for f in scenes[case]:
        centres = _ranked(locate_hands(_mm(f), f.intrinsics))[:BUDGET]
        palms = [f.palm] + ([f.other_palm] if np.isfinite(f.other_palm).all() else [])
        hits.append(any(np.linalg.norm(c - p) < HIT_MM for c in centres for p in palms))
    need = {"third_person": 6, "held_object": 6}.get(case, 7)  # of 8 (the benchmark: 40 frames a case)
    assert sum(hits) >= need, f"{case}: {sum(hits)}/{len(hits)} frames with the hand among the first {BUDGET} candidates"


def test_body_closer_than_the_hand_does_not_take_the_body(scenes):
    for f in scenes["body_closer"][:4]:
        blob = locate_hand(_mm(f), f.intrinsics)
        assert blob is not None
        assert np.linalg.norm(blob.centre - f.palm) < HIT_MM


def _open_hand(intr, z_mm: float, forearm_mm: float = 300.0, occluders=()):
    """``(exact depth (H, W) mm, palm (3,) mm)``: user 2's open hand, palm to the camera, its palm centre at
    ``(0, 0, z_mm)``, with ``forearm_mm`` of forearm and ``occluders`` (noise-free)."""
    from handfusion.hand.kinematics import forward_kinematics
    from handfusion.hand.mapping import palm_centre
    from handfusion.hand.rotations import rotvec_from_matrix
    from handfusion.sim.motion import GESTURES, PALM_TO_CAMERA
    from handfusion.sim.users import User

    model = User.from_index(2).hand_model()
    dofs = np.zeros(cv.N_DOF)
    dofs[cv.ARTICULATION] = GESTURES["open"]
    dofs[cv.GLOBAL_ROTATION] = rotvec_from_matrix(PALM_TO_CAMERA)
    kin = forward_kinematics(dofs, model)
    palm = palm_centre(kin.centres, kin.rotations[cv.HAND], kin.translations[cv.HAND], model)
    shift = np.array([0.0, 0.0, z_mm]) - palm
    exact = render(kin.centres + shift, model, intr, occluders, forearm_length_mm=forearm_mm).depth_mm
    return exact.astype(np.float32), palm + shift


@pytest.mark.parametrize("camera,z_mm", [(KINECT_V2, 1900.0), (SR300, 250.0), (SR300, 200.0)])
def test_working_range_ends_of_two_cameras(camera, z_mm):
    """A hand with its forearm alone in view at the ends of the 0.2-2 m range of palm centres is
    found: at 1.9 m on a 512x424 time-of-flight camera (about 45 grid pixels of hand) and at 0.25
    and 0.2 m on an SR300 (at 0.2 m the hand's front is at the camera's 150 mm limit)."""
    intr = camera.intrinsics
    exact, palm = _open_hand(intr, z_mm)
    noise = DepthNoise(disparity_step_px=0.0) if camera is KINECT_V2 else DepthNoise()
    counts = capture(exact, intr, np.random.default_rng(3), noise)
    blob = locate_hand(counts.astype(np.float32) * np.float32(intr.depth_unit_mm), intr)
    assert blob is not None
    assert np.linalg.norm(blob.centre - palm) < HIT_MM
    # Outside the default range the same hand is not searched for.
    near_only = LocaliserConfig(max_depth_mm=z_mm - 300.0) if z_mm > 1000 else LocaliserConfig(min_depth_mm=z_mm + 200.0)
    assert locate_hand(counts.astype(np.float32) * np.float32(intr.depth_unit_mm), intr, near_only) is None


def test_a_hand_holding_a_rod_across_it_is_a_candidate():
    """A 500 mm rod held 40 mm in front of the palm turns the blob's long axis across the hand:
    both ends of the blob are the rod's, 170 mm from the palm; the blob's nearest part (the rod and
    the hand behind it) is a candidate too, on the hand (the randomised set's held cylinders in
    front of a torso, seed 12345 frame 4)."""
    from handfusion.sim.depth import Occluder

    intr = SR300.intrinsics
    _, palm = _open_hand(intr, 700.0)
    rod = Occluder.capsule(palm + [-250.0, 0.0, -40.0], palm + [250.0, 0.0, -40.0], 20.0)
    exact, _ = _open_hand(intr, 700.0, forearm_mm=250.0, occluders=[rod])
    depth = capture(exact, intr, np.random.default_rng(0), DepthNoise()).astype(np.float32) * np.float32(intr.depth_unit_mm)
    blobs = locate_hands(depth, intr)
    assert len(blobs) == 1 and len(blobs[0].candidates) <= BUDGET
    assert min(np.linalg.norm(c - palm) for c in blobs[0].candidates) < HIT_MM


def test_crop_prior_places_the_palm_from_the_wrist_and_rotation(scenes):
    """The prior's palm from the true wrist and hand rotation lies within 15 mm of the true palm
    (the template's offset against each user's hand), and mirroring twice gives the prior back."""
    for f in scenes["egocentric"] + scenes["third_person"]:
        prior = CropPrior(f.wrist, f.hand_rotation, 80.0)
        assert np.linalg.norm(prior.palm_mm - f.palm) < 15.0
        back = prior.mirrored().mirrored()
        assert np.allclose(back.palm_mm, prior.palm_mm)
        # The mirrored hand's palm offset is mirrored too (3.5 mm across the template's hand frame).
        assert np.allclose(prior.mirrored().palm_mm, prior.palm_mm * [-1, 1, 1], atol=8.0)
    assert np.allclose(CropPrior([1.0, 2.0, 300.0]).palm_mm, [1.0, 2.0, 300.0])


@pytest.mark.parametrize(
    "bad",
    [
        dict(wrist_mm=[1.0, 2.0]),
        dict(wrist_mm=[0.0, np.nan, 400.0]),
        dict(wrist_mm=[0, 0, 400.0], hand_rotation=np.eye(2)),
        dict(wrist_mm=[0, 0, 400.0], radius_mm=0.0),
    ],
)
def test_crop_prior_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="CropPrior"):
        CropPrior(**bad)


def test_settle_near_snaps_a_noisy_prior_to_the_seen_hand(scenes):
    """A prior 30 mm off (an IMU chain's wrist error) is moved onto the seen hand; a prior where
    nothing is seen gives None."""
    rng = np.random.default_rng(0)
    for case in ("body_closer", "egocentric", "two_hands"):
        for f in scenes[case][:3]:
            prior = CropPrior(f.wrist + rng.normal(0.0, 30.0 / np.sqrt(3.0), 3), f.hand_rotation, 80.0)
            c = settle_near(_mm(f), f.intrinsics, prior.palm_mm, prior.radius_mm)
            assert c is not None and np.linalg.norm(c - f.palm) < HIT_MM, case
    f = scenes["egocentric"][0]
    empty = np.zeros_like(_mm(f))
    assert settle_near(empty, f.intrinsics, f.palm, 80.0) is None


# --------------------------------------------------------------------------- the estimator

torch = pytest.importorskip("torch")


@pytest.fixture(scope="module")
def estimator():
    from handfusion.sensors.depth.estimator import DepthPoseEstimator

    torch.set_num_threads(1)
    return DepthPoseEstimator.default()


def _palm_error(pose, palm) -> float:
    from handfusion.sensors.depth.crop import palm_centre_from_joints

    return float(np.linalg.norm(palm_centre_from_joints(pose.joints) - palm)) if pose.hand_found else np.inf


def test_estimator_finds_the_hand_behind_a_closer_body_and_in_egocentric_views(estimator, scenes):
    """From scratch, the estimator's hand (its joints' palm) is the true one in most frames, and each
    pose says where its crop came from."""
    for case in ("body_closer", "egocentric"):
        ok = 0
        for f in scenes[case][:4]:
            pose = estimator.estimate(f.depth, f.intrinsics, f.intrinsics.depth_unit_mm)
            assert pose.crop_source.startswith("blob")
            ok += _palm_error(pose, f.palm) < HIT_MM
        assert ok >= 3, f"{case}: {ok}/4"


def test_a_hand_behind_three_closer_hand_sized_boxes_is_found_from_scratch(estimator):
    """Three boxes of a hand's size, 170 mm nearer than the hand, rank first (as hand-like, nearer);
    the network is confident on none of them, so the estimator goes on to the fourth candidate,
    the hand (three crops at most gave no hand)."""
    from handfusion.sensors.depth.crop import palm_centre_from_joints
    from handfusion.sim.depth import Occluder

    intr = SR300.intrinsics
    boxes = [Occluder.box([x, y, 380.0], (50.0, 50.0, 30.0)) for x, y in ((-150.0, -90.0), (150.0, -90.0), (-150.0, 90.0))]
    exact, palm = _open_hand(intr, 550.0, forearm_mm=200.0, occluders=boxes)
    depth = capture(exact, intr, np.random.default_rng(0), DepthNoise()).astype(np.float32) * np.float32(intr.depth_unit_mm)
    ranked = _ranked(locate_hands(depth, intr))
    assert [np.linalg.norm(c - palm) < HIT_MM for c in ranked[:4]] == [False, False, False, True]
    pose = estimator.estimate(depth, intr, 1.0)
    assert pose.hand_found and pose.crop_source == "blob:4th"
    assert np.linalg.norm(palm_centre_from_joints(pose.joints) - palm) < HIT_MM


def test_the_second_pass_does_not_lose_a_hand_the_first_crop_was_confident_of(estimator):
    """From scratch the crop is re-centred on the first pass's palm; on the randomised-camera set
    (seed 12345, frames 11 and 21 among these) that second pass was at times less confident, below
    the threshold, and the hand was reported missing although the first crop had it."""
    from handfusion.sensors.depth.synth.config import SceneConfig
    from handfusion.sensors.depth.synth.frames import frame_rng, synth_frame

    checked = 0
    for i in range(25):
        fr = synth_frame(frame_rng(12345, i), SceneConfig.test_random())
        depth = _mm(fr)
        ranked = _ranked(locate_hands(depth, fr.intrinsics, estimator.localiser))
        first = estimator._one(depth, fr.intrinsics, ranked[0], {}) if ranked else None
        if first is None or first[1].mean() < estimator.found_threshold:
            continue
        checked += 1
        pose = estimator.estimate(fr.depth, fr.intrinsics, fit_model=False)
        assert pose.hand_found, (i, pose.reason)
    assert checked >= 5


def test_a_prior_picks_the_requested_of_two_hands(estimator, scenes):
    """With the IMU-like prior on the right hand, the right hand is estimated (crop source 'prior')
    and the other hand is reported; while tracking the previous pose is the source."""
    rng = np.random.default_rng(1)
    for f in scenes["two_hands"][:3]:
        prior = CropPrior(f.wrist + rng.normal(0.0, 15.0, 3), f.hand_rotation, 80.0)
        pose = estimator.estimate(f.depth, f.intrinsics, f.intrinsics.depth_unit_mm, prior=prior)
        assert pose.crop_source == "prior"
        assert _palm_error(pose, f.palm) < HIT_MM
        again = estimator.estimate(f.depth, f.intrinsics, f.intrinsics.depth_unit_mm, previous=pose, prior=prior)
        assert again.crop_source == "previous" and _palm_error(again, f.palm) < HIT_MM
    # From scratch the hand taken is one of the two, and the other is reported near its palm (in
    # most frames: where both arms and the torso join into one surface only one hand is a candidate).
    reported = 0
    for f in scenes["two_hands"][:4]:
        pose = estimator.estimate(f.depth, f.intrinsics, f.intrinsics.depth_unit_mm)
        assert pose.hand_found
        mine, other = (f.palm, f.other_palm) if _palm_error(pose, f.palm) < HIT_MM else (f.other_palm, f.palm)
        assert _palm_error(pose, mine) < HIT_MM
        reported += bool(np.linalg.norm(pose.other_hand_centre - other) < 60.0)
    assert reported >= 3


def test_a_prior_of_the_wrong_type_is_refused(estimator, scenes):
    f = scenes["egocentric"][0]
    with pytest.raises(TypeError, match="CropPrior"):
        estimator.estimate(f.depth, f.intrinsics, prior={"wrist_mm": f.wrist})


def test_a_left_hand_prior_is_mirrored_with_the_image(estimator, scenes):
    """side='left' on the mirrored frame with the mirrored prior gives the mirrored estimate."""
    from dataclasses import replace

    f = scenes["two_hands"][0]
    intr = f.intrinsics
    prior = CropPrior(f.wrist, f.hand_rotation, 80.0)
    right = estimator.estimate(f.depth, intr, intr.depth_unit_mm, prior=prior)
    mirrored_intr = replace(intr, cx=intr.width - 1 - intr.cx)
    left = estimator.estimate(f.depth[:, ::-1], mirrored_intr, intr.depth_unit_mm, side="left", prior=prior.mirrored())
    assert left.crop_source == right.crop_source == "prior"
    assert np.allclose(left.joints, right.joints * [-1, 1, 1], atol=1e-3)


def test_locate_hands_on_odd_frames_returns_finite_centres_in_range():
    """Noise, a few valid pixels, a frame all one depth, NaN and inf: no exception, and whatever is
    returned is a finite centre inside the working range (+ the 10 mm push behind the surface)."""
    intr = SR300.intrinsics
    rng = np.random.default_rng(5)
    cfg = LocaliserConfig()
    frames = [
        rng.uniform(0.0, 3000.0, intr.shape),
        np.where(rng.random(intr.shape) < 0.01, 500.0, 0.0),
        np.full(intr.shape, 800.0),
        np.full(intr.shape, np.nan),
        np.full(intr.shape, np.inf),
    ]
    for d in frames:
        for b in locate_hands(d.astype(np.float32), intr):
            for c in b.candidates:
                assert np.all(np.isfinite(c))
                assert cfg.min_depth_mm <= c[2] <= cfg.max_depth_mm + 10.0
    assert locate_hand(np.full(intr.shape, 800.0, np.float32), intr) is None  # a wall facing the camera
