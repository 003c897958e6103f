"""Scripted synthetic sessions with a known truth: a list of extremal-pose transitions and viewpoints.

The hand holds an extremal pose, moves to the next one (fingers start and finish at slightly different
times, cosine-eased, as a person does), holds it, ... while its orientation relative to the camera goes
through scripted viewpoint regions. Distractors are scripted too: excursions (from a to an intermediate
pose and back to a: no transition) and slow moves (longer than the detector's limit: not counted).
Poses are built by forward kinematics (hand.kinematics), the six sensor poses get tracker noise
(hand.synthetic.add_tracker_noise; default: the jitter measured on the real units, bench/results/ik.json
``real_jitter_0.31mm_0.15deg``) and the IK (hand.ik) solves them back: the classifier sees what it would
see live. Used by tests/protocol and bench/protocol.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from bighand_capture.hand.ik import HandIK
from bighand_capture.hand.kinematics import forward_kinematics, shape_frames
from bighand_capture.hand.names import N_DOF
from bighand_capture.hand.shape import HandShape
from bighand_capture.hand.synthetic import add_tracker_noise
from bighand_capture.protocol.poses import FingerRanges, PoseClassifier
from bighand_capture.protocol.transitions import Transition, TransitionDetector
from bighand_capture.recording.annotation import FrameAnnotation
from bighand_capture.sim.demo_session import BENT, EXTENDED, camera_extrinsics, demo_hand_shape

REAL_JITTER = (0.31, 0.15)  # mm, deg RMS: measured on the real units (bench/results/ik.json)
SPEC_NOISE = (1.4, 0.5)  # trakSTAR specification


@dataclass(frozen=True)
class ScriptedTransition:
    """A scripted transition a -> b: the movement starts after frame ``start_frame`` and ends at ``end_frame``."""

    a: int
    b: int
    start_frame: int
    end_frame: int


@dataclass
class ScriptedSession:
    """Annotations as the service would write them, plus the script (the truth)."""

    annotations: list[FrameAnnotation]
    transitions: list[ScriptedTransition]  # the real transitions, in order
    yaw_deg: np.ndarray  # (F,) scripted viewpoint angles (viewpoint module conventions)
    pitch_deg: np.ndarray
    dof: np.ndarray  # (F, 31) true dof (tracker frame)
    excursions: int
    slow_moves: int
    fps: float
    shape: HandShape


def _view_ranges(region: int, egocentric: bool) -> tuple[float, float, float, float]:
    """(yaw centre, yaw half-width, pitch centre, pitch half-width) deg, inside region with a margin."""
    yb, pb = divmod(region, 4)
    if egocentric:
        return -67.5 + 45.0 * yb, 10.0, -78.75 + 22.5 * pb, 5.0
    return (0.0, 90.0, 180.0, -90.0)[yb], 25.0, -67.5 + 45.0 * pb, 10.0


class HandSimulator:
    """A simulated subject in front of the camera, rendered to annotations step by step.

    ``hold`` / ``move`` append frames (curls: 0 extended .. 1 bent per finger; viewpoint yaw/pitch deg);
    ``render`` turns the frames appended since the last call into annotations (forward kinematics,
    tracker noise, IK), continuing frame numbers and capture times, so a closed loop (an operator
    reacting to the detector, bench/protocol.py) is simulated the same way as a fixed script.
    """

    def __init__(self, *, seed: int = 0, fps: float = 60.0, noise: tuple[float, float] = REAL_JITTER,
                 shape: HandShape | None = None, t0_ns: int = 1_000_000_000, reach: float = 1.0) -> None:
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.fps = fps
        self.noise = noise
        self.shape = shape or demo_hand_shape()
        self.sf = shape_frames(self.shape)
        self.ik = HandIK(self.shape)
        self.t0_ns = t0_ns
        self.reach = reach
        self.period_ns = int(round(1e9 / fps))
        self.r_cam, self.t_cam = camera_extrinsics(420.0)
        rest = forward_kinematics(self.sf, np.concatenate([np.zeros(6), EXTENDED.reshape(25)])).joints_mm
        self.centre_h = rest[:6].mean(axis=0)  # palm centre in hand coordinates (rotvec 0: hand frame axes)
        # slow per-dof wobble of the extremes (a person never reaches exactly the same extreme twice)
        self._wobble_f = self.rng.uniform(0.2, 0.6, (5, 5))
        self._wobble_p = self.rng.uniform(0, 2 * np.pi, (5, 5))
        self.frames = 0  # frames rendered so far
        self._renders = 0
        self._curls: list[np.ndarray] = []
        self._views: list[tuple[float, float]] = []

    @property
    def pending(self) -> int:
        """Frames appended and not yet rendered."""
        return len(self._curls)

    def hold(self, code: int, seconds: float, view: tuple[float, float]) -> None:
        """Hold extremal pose ``code`` for ``seconds`` at viewpoint ``view`` (yaw, pitch deg)."""
        b = _bits(code)
        for _ in range(max(1, int(round(seconds * self.fps)))):
            self._curls.append(b)
            self._views.append(view)

    def move(self, c0: np.ndarray, c1: np.ndarray, seconds: float, v0: tuple[float, float], v1: tuple[float, float],
             linear: bool = False) -> None:
        """Move from curls ``c0`` to ``c1`` in ``seconds``: each finger starts and finishes at its own time
        (cosine-eased), unless ``linear`` (all together, constant speed); the view turns from v0 to v1."""
        n = max(2, int(round(seconds * self.fps)))
        start = np.zeros(5) if linear else self.rng.uniform(0.0, 0.25, 5)
        length = np.ones(5) if linear else self.rng.uniform(0.55, 0.75, 5)
        for k in range(1, n + 1):
            u = k / n
            f = np.clip((u - start) / length, 0.0, 1.0)
            e = f if linear else 0.5 - 0.5 * np.cos(np.pi * f)
            self._curls.append(c0 + (c1 - c0) * e)
            w = 0.5 - 0.5 * np.cos(np.pi * u)
            self._views.append((v0[0] + (v1[0] - v0[0]) * w, v0[1] + (v1[1] - v0[1]) * w))

    def render(self) -> tuple[list[FrameAnnotation], np.ndarray, np.ndarray]:
        """Annotations of the pending frames, with their true (N, 31) dof and (N, 2) yaw/pitch deg."""
        c = np.array(self._curls).reshape(-1, 5)
        v = np.array(self._views, dtype=np.float64).reshape(-1, 2)
        self._curls, self._views = [], []
        n = len(c)
        if n == 0:
            return [], np.zeros((0, N_DOF)), v
        t = (self.frames + np.arange(n)) / self.fps
        wobble = 4.0 * np.sin(2 * np.pi * t[:, None, None] * self._wobble_f[None] + self._wobble_p[None])
        fingers = (EXTENDED[None] + self.reach * (BENT - EXTENDED)[None] * c[:, :, None]
                   + wobble * np.array([0, 1, 0, 1, 1])[None, None, :])
        fingers[..., 3] = np.maximum(fingers[..., 3], 3.0)  # PIP flexion > 0: the IK's well-posed region
        dof = np.zeros((n, N_DOF))
        dof[:, 6:] = fingers.reshape(n, 25)
        # orientation: the camera direction d (hand coords) from yaw/pitch; the palm centre at a drifting
        # point in front of the camera; a slow roll about the line of sight
        yaw, pitch = np.deg2rad(v[:, 0]), np.deg2rad(v[:, 1])
        d_h = np.stack([np.cos(pitch) * np.sin(yaw), np.sin(pitch), -np.cos(pitch) * np.cos(yaw)], axis=1)
        p_cam = np.stack([30.0 * np.sin(2 * np.pi * 0.05 * t), 25.0 * np.sin(2 * np.pi * 0.07 * t + 1.0),
                          420.0 + 30.0 * np.sin(2 * np.pi * 0.03 * t)], axis=1)
        d_c = -p_cam / np.linalg.norm(p_cam, axis=1, keepdims=True)
        axis = np.cross(d_h, d_c)  # the minimal rotation taking d_h onto d_c (never antiparallel: d_c ~ -z_cam)
        sin_a = np.linalg.norm(axis, axis=1, keepdims=True)
        angle = np.arctan2(sin_a, np.sum(d_h * d_c, axis=1, keepdims=True))
        align = Rotation.from_rotvec(axis / np.maximum(sin_a, 1e-12) * angle).as_matrix()
        roll = Rotation.from_rotvec(d_c * np.deg2rad(20.0 * np.sin(2 * np.pi * 0.04 * t))[:, None]).as_matrix()
        r_hand_cam = roll @ align
        wrist_cam = p_cam - np.einsum("nij,j->ni", r_hand_cam, self.centre_h)
        dof[:, 0:3] = (wrist_cam - self.t_cam) @ self.r_cam  # r_cam^T (x - t)
        dof[:, 3:6] = Rotation.from_matrix(self.r_cam.T @ r_hand_cam).as_rotvec(degrees=True)
        fk = forward_kinematics(self.sf, dof)
        pos, quat = add_tracker_noise(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz, position_rms_mm=self.noise[0],
                                      orientation_rms_deg=self.noise[1], seed=[self.seed, 1, self._renders])
        ik = self.ik.solve_batch(pos, quat)
        joints_cam = ik.joints_mm @ self.r_cam.T + self.t_cam
        valid = ik.valid
        anns = [FrameAnnotation(depth_sequence=self.frames + i, frame_capture_ns=self.t0_ns + (self.frames + i) * self.period_ns,
                                sync_class="paired", joints_camera_mm=joints_cam[i], angles_deg=ik.dof[i],
                                joint_valid=valid[i])
                for i in range(n)]
        self.frames += n
        self._renders += 1
        return anns, dof, v


def _bits(code: int) -> np.ndarray:
    return ((code >> np.arange(5)) & 1).astype(np.float64)


def random_view(rng: np.random.Generator, region: int, egocentric: bool = False) -> tuple[float, float]:
    """A (yaw, pitch) deg inside viewpoint ``region``, away from its edges."""
    yc, yw, pc, pw = _view_ranges(region, egocentric)
    return yc + rng.uniform(-yw, yw), pc + rng.uniform(-pw, pw)


def scripted_session(
    n_steps: int,
    *,
    seed: int = 0,
    fps: float = 60.0,
    noise: tuple[float, float] = REAL_JITTER,
    egocentric: bool = False,
    pose_sequence: list[int] | None = None,
    region_sequence: list[int] | None = None,
    distractors: bool = True,
    shape: HandShape | None = None,
    t0_ns: int = 1_000_000_000,
    reach: float = 1.0,
) -> ScriptedSession:
    """A session of ``n_steps`` steps (each a transition, or with ``distractors`` now and then an
    excursion or a slow move); poses random unless ``pose_sequence`` (start pose then one target per
    step) is given, viewpoint regions random unless ``region_sequence`` (one per step) is. ``reach``: the
    fraction of the demo hand's extended -> bent range this subject's fingers reach (a stiff hand < 1)."""
    sim = HandSimulator(seed=seed, fps=fps, noise=noise, shape=shape, t0_ns=t0_ns, reach=reach)
    rng = sim.rng
    poses = list(pose_sequence) if pose_sequence is not None else None
    if poses is not None and len(poses) != n_steps + 1:
        raise ValueError(f"pose_sequence: expected {n_steps + 1} codes (start + one per step), got {len(poses)}")
    truth: list[ScriptedTransition] = []
    excursions = slow = 0

    def region_view(step: int) -> tuple[float, float]:
        reg = region_sequence[step] if region_sequence is not None else int(rng.integers(0, 16))
        return random_view(rng, reg, egocentric)

    a = poses[0] if poses is not None else int(rng.integers(0, 32))
    view = region_view(0)
    sim.hold(a, rng.uniform(0.4, 0.8), view)
    for step in range(n_steps):
        r = rng.uniform() if distractors else 1.0
        new_view = region_view(step)
        if r < 0.08:  # excursion: part of the way to an intermediate pose and back to a
            mid = _bits(a).copy()
            fingers = rng.choice(5, size=int(rng.integers(1, 4)), replace=False)
            mid[fingers] = 0.5 + rng.uniform(-0.12, 0.12, len(fingers))
            sim.move(_bits(a), mid, rng.uniform(0.3, 0.6), view, new_view)
            sim.move(mid, _bits(a), rng.uniform(0.3, 0.6), new_view, new_view)
            sim.hold(a, rng.uniform(0.3, 0.6), new_view)
            excursions += 1
        else:
            b = poses[step + 1] if poses is not None else int(rng.choice([c for c in range(32) if c != a]))
            if b == a:
                raise ValueError(f"pose_sequence: step {step} repeats pose {a}")
            is_slow = r < 0.12
            start = sim.pending - 1
            if is_slow:  # all fingers together, linearly: > 3 s between leaving a and reaching b
                sim.move(_bits(a), _bits(b), rng.uniform(8.0, 10.0), view, new_view, linear=True)
            else:
                sim.move(_bits(a), _bits(b), rng.uniform(0.5, 1.5), view, new_view)
            end = sim.pending - 1
            sim.hold(b, rng.uniform(0.3, 0.8), new_view)
            if is_slow:
                slow += 1
            else:
                truth.append(ScriptedTransition(a, b, start, end))
            a = b
        view = new_view
    anns, dof, v = sim.render()
    return ScriptedSession(anns, truth, v[:, 0].copy(), v[:, 1].copy(), dof, excursions, slow, fps, sim.shape)


def match_transitions(detected: list[Transition], truth: list[ScriptedTransition]) -> int:
    """Detected transitions matching a scripted one one-to-one: the same (a, b), and the detected frame
    range inside the scripted movement (its last frame at a .. its first frame at b, +-1 frame)."""
    used = np.zeros(len(truth), dtype=bool)
    n = 0
    for d in detected:
        for k, s in enumerate(truth):
            if not used[k] and (d.a, d.b) == (s.a, s.b) and s.start_frame - 1 <= d.start_frame <= d.end_frame <= s.end_frame + 1:
                used[k] = True
                n += 1
                break
    return n


def precision_recall(detected: list[Transition], truth: list[ScriptedTransition]) -> tuple[float, float]:
    """(precision, recall) of detected transitions against the script."""
    m = match_transitions(detected, truth)
    return m / max(1, len(detected)), m / max(1, len(truth))


def detect_transitions(annotations: list[FrameAnnotation], ranges: FingerRanges | None = None
                       ) -> tuple[list[Transition], TransitionDetector]:
    """The pose classifier and the transition detector alone over annotations in order (frame = index)."""
    pc = PoseClassifier(ranges or FingerRanges())
    td = TransitionDetector()
    out = []
    for i, a in enumerate(annotations):
        st = pc.update(a.angles_deg)
        tr = td.update(i, a.frame_capture_ns, None if st is None else st.extremal)
        if tr is not None:
            out.append(tr)
    return out, td
