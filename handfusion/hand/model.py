"""The H_G sphere-mesh hand model: centres, radii, blocks and a kinematic tree of phalanges.

A :class:`HandModel` is an immutable value.  It is built either by :func:`default_hand`
(the project's own parametric right or left hand) or read from hmodel files
(:mod:`handfusion.hand.hmodel_io`).  All lengths are millimetres, in the hand frame at rest
(see :mod:`handfusion.conventions`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache

import numpy as np

from .. import conventions as cv
from ..values import frozen_array
from .rotations import rotation_y, rotation_z


@dataclass(frozen=True, eq=False)
class HandModel:
    """A sphere-mesh hand with its kinematic tree.

    Attributes (``n`` centres, ``P`` phalanges in :data:`~handfusion.conventions.PHALANGES` order):
        side: ``"right"`` or ``"left"``.
        rest_centres: ``(n, 3)`` mm, centres in the hand frame at the rest pose (all DOFs 0).
        radii: ``(n,)`` mm.
        blocks: capsules (2 centre indices) and wedges (3), as index tuples.
        rest_rotations: ``(P, 3, 3)`` each phalange's rest rotation relative to its parent.
        rest_translations: ``(P, 3)`` mm, each phalange's origin in its parent's frame.
        centre_phalange: ``(n,)`` the phalange each centre moves with.
        dof_signs: ``(N_DOF_WITH_TWIST,)`` +1 or -1: the sign with which each DOF drives its axis
            (a mirrored left hand turns abduction and twist the other way so that one DOF vector
            means one anatomical pose for both hands).
        centre_names: names of the centres, :data:`~handfusion.conventions.HG_CENTRES` by default.
    """

    side: str
    rest_centres: np.ndarray
    radii: np.ndarray
    blocks: tuple[tuple[int, ...], ...]
    rest_rotations: np.ndarray
    rest_translations: np.ndarray
    centre_phalange: np.ndarray
    dof_signs: np.ndarray
    centre_names: tuple[str, ...] = field(default=cv.HG_CENTRES)

    def __post_init__(self):
        cv.check_side(self.side)
        n, p = len(self.centre_names), len(cv.PHALANGES)
        for name, value, shape in (
            ("rest_centres", self.rest_centres, (n, 3)),
            ("radii", self.radii, (n,)),
            ("rest_rotations", self.rest_rotations, (p, 3, 3)),
            ("rest_translations", self.rest_translations, (p, 3)),
            ("centre_phalange", self.centre_phalange, (n,)),
            ("dof_signs", self.dof_signs, (cv.N_DOF_WITH_TWIST,)),
        ):
            if np.shape(value) != shape:
                raise ValueError(f"HandModel.{name} must have shape {shape}, got {np.shape(value)}")
            dtype = int if name == "centre_phalange" else float
            object.__setattr__(self, name, frozen_array(value, dtype))
        object.__setattr__(self, "blocks", tuple(tuple(int(i) for i in b) for b in self.blocks))
        for b in self.blocks:
            if len(b) not in (2, 3) or not all(0 <= i < n for i in b):
                raise ValueError(f"HandModel block {b} must hold 2 or 3 centre indices below {n}")

    # ------------------------------------------------------------------ derived geometry

    @cached_property
    def rest_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Global rest frames: ``(P, 3, 3)`` rotations and ``(P, 3)`` origins (mm), hand frame."""
        rot = np.empty((len(cv.PHALANGES), 3, 3))
        pos = np.empty((len(cv.PHALANGES), 3))
        for p in range(len(cv.PHALANGES)):  # model construction, not a hot path
            parent = PARENTS[p]
            if parent < 0:
                rot[p], pos[p] = self.rest_rotations[p], self.rest_translations[p]
            else:
                rot[p] = rot[parent] @ self.rest_rotations[p]
                pos[p] = pos[parent] + rot[parent] @ self.rest_translations[p]
        rot.setflags(write=False)
        pos.setflags(write=False)
        return rot, pos

    @cached_property
    def centre_offsets(self) -> np.ndarray:
        """``(n, 3)`` mm: each centre in the local frame of the phalange it moves with."""
        rot, pos = self.rest_frames
        ph = self.centre_phalange
        return frozen_array(np.einsum("nji,nj->ni", rot[ph], self.rest_centres - pos[ph]))

    @cached_property
    def hd_centre_index(self) -> np.ndarray:
        """``(21,)`` index of the centre each H_D joint maps to (supplement §3)."""
        index = {name: i for i, name in enumerate(self.centre_names)}
        return frozen_array([index[cv.HD_TO_HG[j]] for j in cv.HD_JOINTS], int)

    @cached_property
    def rest_joints(self) -> np.ndarray:
        """``(21, 3)`` mm: H_D joints at the rest pose, hand frame."""
        return frozen_array(self.rest_centres[self.hd_centre_index])

    @cached_property
    def phalange_lengths(self) -> np.ndarray:
        """``(5, 3)`` mm: each digit's phalange lengths, base joint to tip."""
        j = self.rest_joints[cv.FINGER_CHAINS]
        return frozen_array(np.linalg.norm(np.diff(j, axis=1), axis=-1))

    @cached_property
    def chain_directions(self) -> np.ndarray:
        """``(5, 3, 3)`` unit direction of each digit joint's child in its phalange frame at rest.

        Along +Y for the project's models; angle extraction measures rotations from it.
        """
        rot, pos = self.rest_frames
        j = self.rest_joints[cv.FINGER_CHAINS]
        bone = np.diff(j, axis=1)
        local = np.einsum("fkji,fkj->fki", rot[cv.FINGER_PHALANGES], bone)
        return frozen_array(local / np.linalg.norm(local, axis=-1, keepdims=True))

    def with_shape(self, phalange_lengths, base_joints=None) -> HandModel:
        """This hand with other bone lengths (and knuckle positions): a personalised shape.

        ``phalange_lengths (5, 3)`` mm, base joint to tip per digit; ``base_joints (5, 3)`` mm, the
        digits' base joints in the hand frame (the knuckles' layout; kept if None).  Rest
        rotations, radii and the offsets of centres off the bone axes stay; centres along a
        phalange move with its length.
        """
        lengths = np.asarray(phalange_lengths, float)
        if lengths.shape != (len(cv.FINGERS), 3) or not np.all(np.isfinite(lengths) & (lengths > 1.0)):
            raise ValueError(f"phalange_lengths must be (5, 3) finite lengths above 1 mm, got {lengths!r}")
        old = self.phalange_lengths
        offsets = np.array(self.centre_offsets)
        trans = np.array(self.rest_translations)
        for k in (1, 2):  # the second and third phalanges start one bone further along +Y
            trans[cv.FINGER_PHALANGES[:, k]] = trans[cv.FINGER_PHALANGES[:, k]] * (lengths[:, k - 1] / old[:, k - 1])[:, None]
        if base_joints is not None:
            base = np.asarray(base_joints, float)
            if base.shape != (len(cv.FINGERS), 3) or not np.all(np.isfinite(base)):
                raise ValueError(f"base_joints must be (5, 3) finite positions in mm, got {base!r}")
            rot, pos = self.rest_frames
            trans[cv.FINGER_PHALANGES[:, 0]] = (base - pos[cv.HAND]) @ rot[cv.HAND]
        # Centres on a digit's last phalange (its tip, the thumb's pulp) stretch with its length.
        for f in range(len(cv.FINGERS)):
            on_last = self.centre_phalange == cv.FINGER_PHALANGES[f, 2]
            offsets[on_last, 1] *= lengths[f, 2] / old[f, 2]
        moved = replace(self, rest_translations=trans)
        rot, pos = moved.rest_frames
        ph = self.centre_phalange
        return replace(moved, rest_centres=np.einsum("nij,nj->ni", rot[ph], offsets) + pos[ph])


#: ``(P,)`` parent phalange index (-1 for the root).
PARENTS = np.array(
    [
        -1 if p == "hand" else cv.HAND if p.endswith("1") or p == "forearm" else cv.PHALANGE_INDEX[p[:-1] + str(int(p[-1]) - 1)]
        for p in cv.PHALANGES
    ]
)

#: Kinematic levels: lists of phalanges whose parents are all in earlier levels.
LEVELS: tuple[np.ndarray, ...] = (
    np.array([cv.HAND]),
    np.concatenate([cv.FINGER_PHALANGES[:, 0], [cv.FOREARM]]),
    cv.FINGER_PHALANGES[:, 1],
    cv.FINGER_PHALANGES[:, 2],
)


def _frame_from_y(y, x_hint) -> np.ndarray:
    """Rotation whose columns are X, Y, Z with Y along ``y`` and X as close to ``x_hint`` as possible."""
    y = np.asarray(y, float) / np.linalg.norm(y)
    x = np.asarray(x_hint, float) - np.dot(x_hint, y) * y
    x /= np.linalg.norm(x)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


# --------------------------------------------------------------------------- the default hand

#: Reference hand size the radii and offsets below are given for (mm).
REFERENCE_LENGTH_MM = 189.0
REFERENCE_BREADTH_MM = 85.0

#: Segment lengths as fractions of hand length (Buchholz, Armstrong & Goldstein 1992):
#: metacarpal, proximal, middle, distal (thumb: metacarpal, proximal, distal).
BUCHHOLZ_FRACTIONS = {
    "thumb": (0.251, 0.196, 0.158),
    "index": (0.374, 0.265, 0.143, 0.097),
    "middle": (0.373, 0.277, 0.170, 0.108),
    "ring": (0.336, 0.259, 0.165, 0.107),
    "pinky": (0.295, 0.206, 0.117, 0.093),
}

# Knuckle (MCP) layout: x in breadths (radial +), z in breadths (volar +).  The middle MCP lies
# on the Y axis and the index and pinky MCPs on the palm plane z = 0, so the hand frame that
# angle extraction builds from these joints coincides with the model's frame for every size.
_MCP_X = {"index": 0.25, "middle": 0.0, "ring": -0.20, "pinky": -0.38}
_MCP_Z = {"index": 0.0, "middle": -0.03, "ring": -0.02, "pinky": 0.0}
# The middle MCP sits where the middle finger's phalanges end at the hand length; the others
# keep the metacarpal differences of Buchholz's table.
_WRIST_TO_CMC = 1.0 - sum(BUCHHOLZ_FRACTIONS["middle"])
# Relaxed splay of each finger at zero abduction, radians about the hand's Z (ulnar +).
_SPLAY = {"index": np.radians(-4.0), "middle": 0.0, "ring": np.radians(4.0), "pinky": np.radians(9.0)}
# Thumb CMC position (breadths radial, lengths distal, breadths volar) and rest direction.
_THUMB_CMC = (0.16, 0.06, 0.08)
_THUMB_RADIAL_DEG, _THUMB_VOLAR_DEG, _THUMB_PRONATION_DEG = 40.0, 25.0, 35.0

# Radii at the reference size, mm (scaled with breadth).
_DIGIT_RADII = {  # base, bottom, middle, top
    "thumb": (14.0, 10.5, 8.5, 7.2),
    "index": (9.0, 8.2, 6.6, 5.6),
    "middle": (9.2, 8.4, 6.8, 5.8),
    "ring": (8.6, 7.8, 6.3, 5.4),
    "pinky": (7.6, 6.8, 5.6, 4.8),
}
_OTHER_RADII = {
    "palm_pinky": 9.5,
    "palm_ring": 10.5,
    "palm_middle": 11.0,
    "palm_index": 10.0,
    "palm_thumb": 6.0,
    "palm_back": 14.0,
    "palm_right": 13.5,
    "palm_left": 13.5,
    "pinky_membrane": 2.5,
    "ring_membrane": 2.5,
    "middle_membrane": 2.5,
    "index_membrane": 2.5,
    "thumb_additional": 5.5,
    "thumb_fold": 7.5,
    "wrist_top_left": 14.0,
    "wrist_top_right": 14.0,
    "wrist_bottom_left": 16.0,
    "wrist_bottom_right": 16.0,
}

#: Block topology by centre names: digit capsules, thumb wedge, palm and membrane wedges, forearm.
DEFAULT_BLOCKS: tuple[tuple[str, ...], ...] = tuple(
    b
    for f in ("pinky", "ring", "middle", "index")
    for b in ((f"{f}_middle", f"{f}_top"), (f"{f}_bottom", f"{f}_middle"), (f"{f}_base", f"{f}_bottom"))
) + (
    ("thumb_middle", "thumb_top"),
    ("thumb_bottom", "thumb_middle"),
    ("thumb_base", "thumb_bottom", "thumb_fold"),
    ("palm_right", "palm_ring", "palm_pinky"),
    ("palm_back", "palm_right", "palm_ring"),
    ("palm_back", "palm_middle", "palm_ring"),
    ("palm_back", "palm_left", "palm_middle"),
    ("palm_left", "palm_index", "palm_middle"),
    ("palm_pinky", "ring_membrane", "pinky_membrane"),
    ("palm_ring", "palm_pinky", "ring_membrane"),
    ("palm_ring", "middle_membrane", "ring_membrane"),
    ("palm_middle", "palm_ring", "middle_membrane"),
    ("palm_index", "palm_middle", "middle_membrane"),
    ("palm_index", "middle_membrane", "index_membrane"),
    ("thumb_base", "thumb_fold", "palm_thumb"),
    ("thumb_top", "thumb_additional"),
    ("wrist_bottom_left", "wrist_top_left", "wrist_top_right"),
    ("wrist_bottom_right", "wrist_bottom_left", "wrist_top_right"),
)

_MIRROR = np.diag([-1.0, 1.0, 1.0])


def default_hand(
    side: str = "right",
    length_mm: float = REFERENCE_LENGTH_MM,
    breadth_mm: float = REFERENCE_BREADTH_MM,
    digit_scale=(1.0, 1.0, 1.0, 1.0, 1.0),
) -> HandModel:
    """The project's default sphere-mesh hand (see :func:`_default_hand`); built once per size and
    shared, as the model is immutable (building one is not free, and per-model caches such as
    the palm axes' offset then hit)."""
    scale = tuple(float(s) for s in np.broadcast_to(np.asarray(digit_scale, float), (len(cv.FINGERS),)))
    return _default_hand(side, float(length_mm), float(breadth_mm), scale)


@lru_cache(maxsize=64)
def _default_hand(side: str, length_mm: float, breadth_mm: float, digit_scale: tuple) -> HandModel:
    """The project's default sphere-mesh hand.

    Args:
        side: ``"right"`` or ``"left"`` (the left hand is the mirror image of the right).
        length_mm: hand length, wrist crease to the middle fingertip (adults ≈ 170–205 mm).
        breadth_mm: hand breadth across the knuckles (adults ≈ 75–95 mm).
        digit_scale: per digit (thumb … pinky), a factor on its phalange lengths: individual
            variation around the proportions (1.0 each by default).

    Segment lengths follow Buchholz et al. (1992) as fractions of hand length; knuckle spacing,
    radii and palm centres scale with breadth.  At the rest pose the digits are straight.
    """
    cv.check_side(side)
    if not (50.0 <= length_mm <= 400.0 and 20.0 <= breadth_mm <= 200.0):
        raise ValueError(f"hand size out of range: length {length_mm} mm, breadth {breadth_mm} mm")
    L, B = float(length_mm), float(breadth_mm)
    digit_scale = np.broadcast_to(np.asarray(digit_scale, float), (len(cv.FINGERS),))
    if not np.all((digit_scale > 0.5) & (digit_scale < 1.5)):
        raise ValueError(f"digit_scale must lie in (0.5, 1.5), got {digit_scale}")
    r_scale = B / REFERENCE_BREADTH_MM
    n_p = len(cv.PHALANGES)
    rest_rot = np.tile(np.eye(3), (n_p, 1, 1))
    rest_trans = np.zeros((n_p, 3))
    centres: dict[str, np.ndarray] = {}
    attach: dict[str, int] = {}
    radii = {name: r * r_scale for name, r in _OTHER_RADII.items()}

    for f, digit in enumerate(cv.FINGERS):
        p1, p2, p3 = cv.FINGER_PHALANGES[f]
        fr = BUCHHOLZ_FRACTIONS[digit]
        if digit == "thumb":
            base = np.array([_THUMB_CMC[0] * B, _THUMB_CMC[1] * L, _THUMB_CMC[2] * B])
            rad, vol = np.radians(_THUMB_RADIAL_DEG), np.radians(_THUMB_VOLAR_DEG)
            y = np.array([np.sin(rad) * np.cos(vol), np.cos(rad) * np.cos(vol), np.sin(vol)])
            # Flexion axis close to dorsal; pronation turns the thumb's flexion towards the palm.
            rest_rot[p1] = _frame_from_y(y, [0.0, 0.0, -1.0]) @ rotation_y(np.radians(_THUMB_PRONATION_DEG))
            lengths = np.array(fr) * L * digit_scale[f]
        else:
            base = np.array([_MCP_X[digit] * B, (_WRIST_TO_CMC + fr[0]) * L, _MCP_Z[digit] * B])
            rest_rot[p1] = rotation_z(_SPLAY[digit])
            lengths = np.array(fr[1:]) * L * digit_scale[f]
        r_base, r_bottom, r_middle, r_top = (r * r_scale for r in _DIGIT_RADII[digit])
        # The top centre sits one tip radius inside the fingertip.
        lengths[2] -= r_top
        rest_trans[p1] = base
        rest_trans[p2] = [0.0, lengths[0], 0.0]
        rest_trans[p3] = [0.0, lengths[1], 0.0]
        frame = rest_rot[p1]
        names = ("base", "bottom", "middle", "top")
        pts = [base, base + frame[:, 1] * lengths[0], base + frame[:, 1] * lengths[:2].sum(), base + frame[:, 1] * lengths.sum()]
        for name, pt, ph, r in zip(names, pts, (p1, p2, p3, p3), (r_base, r_bottom, r_middle, r_top)):
            centres[f"{digit}_{name}"] = pt
            attach[f"{digit}_{name}"] = ph
            radii[f"{digit}_{name}"] = r
        if digit == "thumb":
            # Thenar fold towards the index, pulp sphere on the distal phalange.
            centres["thumb_fold"] = base + frame @ np.array([0.0, 0.45 * lengths[0], -0.07 * B])
            attach["thumb_fold"] = p1
            centres["thumb_additional"] = pts[2] + frame @ np.array([0.0, 0.6 * lengths[2], -0.3 * r_top])
            attach["thumb_additional"] = p3
        else:
            centres[f"{digit}_membrane"] = base + frame @ np.array([0.0, 0.35 * lengths[0], -0.35 * r_base])
            attach[f"{digit}_membrane"] = p1
            centres[f"palm_{digit}"] = base + np.array([0.0, -0.03 * L, 0.01 * B])
            attach[f"palm_{digit}"] = cv.HAND

    # Palm and forearm ("left" is the radial side, "right" the ulnar side, as in hmodel's mesh).
    for name, xyz, ph in (
        ("palm_thumb", (0.33 * B, 0.38 * L, 0.02 * B), cv.HAND),
        ("palm_back", (0.0, 0.0, 0.0), cv.HAND),
        ("palm_left", (0.12 * B, 0.02 * L, 0.0), cv.HAND),
        ("palm_right", (-0.14 * B, 0.01 * L, 0.0), cv.HAND),
        ("wrist_top_left", (0.11 * B, -0.02 * L, 0.0), cv.FOREARM),
        ("wrist_top_right", (-0.11 * B, -0.02 * L, 0.0), cv.FOREARM),
        ("wrist_bottom_left", (0.05 * B, -0.30 * L, 0.0), cv.FOREARM),
        ("wrist_bottom_right", (-0.05 * B, -0.30 * L, 0.0), cv.FOREARM),
    ):
        centres[name] = np.array(xyz)
        attach[name] = ph

    rest_centres = np.array([centres[n] for n in cv.HG_CENTRES])
    signs = np.ones(cv.N_DOF_WITH_TWIST)
    # The forearm hangs off the hand: the hand's rotation relative to the forearm is the wrist's.
    signs[cv.WRIST_DOFS] = -1.0
    if side == "left":
        # Mirror x; conjugating rotations keeps them proper but turns Z and Y rotations round.
        rest_centres = rest_centres @ _MIRROR
        rest_trans = rest_trans @ _MIRROR
        rest_rot = _MIRROR @ rest_rot @ _MIRROR
        signs[cv.ABDUCTION] = -1.0
        signs[cv.TWIST] = -1.0
        signs[cv.DOF_INDEX["wrist_abduction"]] = 1.0
    index = cv.HG_INDEX
    return HandModel(
        side=side,
        rest_centres=rest_centres,
        radii=np.array([radii[n] for n in cv.HG_CENTRES]),
        blocks=tuple(tuple(index[n] for n in b) for b in DEFAULT_BLOCKS),
        rest_rotations=rest_rot,
        rest_translations=rest_trans,
        centre_phalange=np.array([attach[n] for n in cv.HG_CENTRES]),
        dof_signs=signs,
    )
