"""Several people in view, on real footage: two takes of the lab composited side by side (the
subject of cam01 on the left, of cam03 on the right, each a real person in a real image), and
sports2d (a man on a box, a woman walking by on the grass in front of it).

Each person is found on every frame and keeps one id; every way of choosing the subject follows
that person on every frame, and never puts a keypoint of theirs on the other one; a person who
leaves and comes back gets their id back, a stranger who enters a new one. The image regions
below were read off the frames by eye, not from a run of the code."""

from __future__ import annotations

import copy
import itertools
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from shared_paths import DATA
from test_capture import FramesInMemory, load_report

from physcap.capture import CaptureOptions, capture
from physcap.conventions import MEDIAPIPE_33
from physcap.detect import SameBody, has_person
from physcap.errors import ConfigError
from physcap.people import (
    SUBJECT_WINDOW_S,
    PeopleTracker,
    SubjectChoice,
    SubjectFollower,
    TrackedPeople,
    list_people,
)
from physcap.sources import open_source

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
LAB = DATA / "footage" / "pose2sim_balancing" / "videos"
SPORTS2D = DATA / "video" / "sports2d_demo.mp4"
HALF = (540, 960)  # each view's size in the composite (a quarter of its 1080x1920 pixels)
COMPOSITE_FRAMES = 100
# The composite with people leaving and entering: the left person is hidden (grey) for half a
# second, and the right one, a stranger, enters while they are away.
LEFT_AWAY = range(30, 60)
RIGHT_ARRIVES = 45
GREY = 128
# The people stand over 100 px (on the composite's pixels) from the edges between the views.
MARGIN = 40


def write_composite(path: Path, frames: int, hidden=lambda index, side: False, plays: int = 1) -> Path:
    """cam01 beside cam03 (the same instants), each downscaled to ``HALF``, ``plays`` times
    over; ``hidden(index, side)`` greys out a side ("left"/"right") of a frame."""
    images = []
    with open_source(str(LAB / "cam01.mp4")) as left, open_source(str(LAB / "cam03.mp4")) as right:
        fps = left.fps
        for index, (a, b) in enumerate(zip(left, right, strict=False)):
            if index >= frames:
                break
            halves = [cv2.resize(f.image, HALF, interpolation=cv2.INTER_AREA) for f in (a, b)]
            for half, side in zip(halves, ("left", "right"), strict=True):
                if hidden(index, side):
                    half[:] = GREY
            images.append(np.hstack(halves))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (2 * HALF[0], HALF[1]))
    for image in images * plays:
        writer.write(image)
    writer.release()
    return path


def people_per_frame(video: Path, frames: int | None = None) -> tuple[list, PeopleTracker | None]:
    """Each frame with its people (``physcap.people.Seen``) as the capture's tracker gives
    them, and the tracker as it was when the subject is chosen (the first frame a second after
    the first with anybody), as ``SubjectFollower`` sees it."""
    found, at_choice, first = [], None, None
    with open_source(str(video)) as source, TrackedPeople() as people:
        for frame in source:
            if frames is not None and frame.index >= frames:
                break
            seen = people.process(frame)
            found.append((frame, seen))
            first = frame.t if first is None and seen else first
            if at_choice is None and first is not None and frame.t - first >= SUBJECT_WINDOW_S:
                at_choice = copy.deepcopy(people.tracker)
    return found, at_choice


def on_side(keypoints, side: str) -> bool:
    """Whether every confident keypoint lies in the composite's ``side`` half, give or take
    ``MARGIN`` (a person at the edge of their view reaches over it by a few pixels: the
    landmarks run on past the edge of the image the CNN sees)."""
    x = keypoints.image_xy[keypoints.confidence >= 0.5, 0]
    inside = x < HALF[0] + MARGIN if side == "left" else x >= HALF[0] - MARGIN
    return bool(x.size) and bool(np.all(inside))


def side_of(keypoints) -> str:
    return "left" if np.median(keypoints.image_xy[:, 0]) < HALF[0] else "right"


@pytest.fixture(scope="module")
def composite(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_composite(tmp_path_factory.mktemp("composite") / "two.mp4", COMPOSITE_FRAMES)


@pytest.fixture(scope="module")
def tracked_composite(composite: Path) -> tuple[list, PeopleTracker]:
    return people_per_frame(composite)


@pytest.fixture(scope="module")
def composite_people(tracked_composite: tuple[list, PeopleTracker]) -> list:
    return tracked_composite[0]


def test_each_person_of_the_composite_is_found_on_every_frame_under_one_id(composite_people: list) -> None:
    ids = {"left": set(), "right": set()}
    for _, seen in composite_people:
        assert len(seen) == 2
        for person in seen:
            side = side_of(person.keypoints)
            assert on_side(person.keypoints, side)  # all of the body on one side: no mixture
            ids[side].add(person.id)
    assert len(ids["left"]) == len(ids["right"]) == 1 and ids["left"] != ids["right"]


def _expected_sides(composite_people: list) -> dict[str, str]:
    """Which side each rule should choose, from the keypoints (by the rules' definitions)."""
    names = MEDIAPIPE_33.names

    def body_length(k) -> float:
        xy = k.image_xy

        def mid(joint: str) -> np.ndarray:
            return (xy[names.index(f"left_{joint}")] + xy[names.index(f"right_{joint}")]) / 2

        points = [mid("shoulder"), mid("hip"), mid("knee"), mid("ankle")]
        return sum(float(np.linalg.norm(p - q)) for p, q in zip(points, points[1:], strict=False))

    first_second = [seen for frame, seen in composite_people if frame.t < 1.0]
    lengths = {"left": [], "right": []}
    for seen in first_second:
        for person in seen:
            lengths[side_of(person.keypoints)].append(body_length(person.keypoints))
    larger = max(lengths, key=lambda side: np.median(lengths[side]))
    middle = np.array([HALF[0], HALF[1] / 2])
    centres = {}
    for person in composite_people[0][1]:
        seen = person.keypoints.image_xy[person.keypoints.confidence >= 0.5]
        side = side_of(person.keypoints)
        centres[side] = float(np.linalg.norm((seen.min(axis=0) + seen.max(axis=0)) / 2 - middle))
    # Both are seen on every frame: the longest seen is the larger one.
    return {"largest": larger, "auto": larger, "center": min(centres, key=centres.get)}


@pytest.mark.parametrize(
    ("choice", "side"),
    [
        ("270,480", "left"),
        ("810,480", "right"),
        ("largest", None),
        ("center", None),
        ("auto", None),
        ("id:left", "left"),
        ("id:right", "right"),
    ],
)
def test_every_choice_follows_its_person_on_every_frame(
    tracked_composite: tuple[list, PeopleTracker], choice: str, side: str | None
) -> None:
    composite_people, at_choice = tracked_composite
    side = side or _expected_sides(composite_people)[choice]
    if choice.startswith("id:"):
        first = composite_people[0][1]
        choice = str(next(p.id for p in first if side_of(p.keypoints) == side))
    follower = SubjectFollower(SubjectChoice.parse(choice), (2 * HALF[0], HALF[1]))
    items = [(frame, seen, 0.0, 0.0) for frame, seen in composite_people]
    followed = list(follower.follow(items, lambda: at_choice))
    assert [item[0].index for item in followed] == [frame.index for frame, _ in composite_people]
    assert all(has_person(k) and on_side(k, side) for _, k, *_ in followed)


def test_who_leaves_and_comes_back_keeps_the_id_and_a_stranger_gets_a_new_one(tmp_path: Path) -> None:
    def hidden(index: int, side: str) -> bool:
        return (side == "left" and index in LEFT_AWAY) or (side == "right" and index < RIGHT_ARRIVES)

    video = write_composite(tmp_path / "away.mp4", COMPOSITE_FRAMES, hidden)
    ids = {"left before": set(), "left after": set(), "right": set()}
    for frame, seen in people_per_frame(video)[0]:
        for person in seen:
            if side_of(person.keypoints) == "left":
                assert frame.index not in LEFT_AWAY
                ids["left before" if frame.index < LEFT_AWAY.start else "left after"].add(person.id)
            else:
                assert on_side(person.keypoints, "right") and frame.index >= RIGHT_ARRIVES
                ids["right"].add(person.id)
    assert ids["left before"] == ids["left after"] and len(ids["left before"]) == 1
    assert len(ids["right"]) == 1 and ids["right"] != ids["left before"]


def assert_posed_over(result, side: str) -> None:
    """Every frame posed, on the person of ``side``: Stage I's joints project into their half."""
    report = result.report
    assert report["input"]["frames_of_mixed_bodies"] == 0
    assert report["input"]["frames_without_person"] == 0 and result.motion.valid.all()
    calibration = result.calibration
    T = np.linalg.inv(calibration.T_world_camera)
    for q in result.motion.q_kinematic:
        world = calibration.character.point_positions(q)
        pixels = calibration.intrinsics.project(world @ T[:3, :3].T + T[:3, 3])
        inside = pixels[:, 0] < HALF[0] if side == "left" else pixels[:, 0] >= HALF[0]
        assert inside.mean() >= 0.95


def test_capture_follows_the_person_of_an_id_from_physcap_people(composite: Path, tmp_path: Path) -> None:
    listed, _ = list_people(str(composite), 0.5)
    left = next(p.id for p in listed if (p.first_box[0] + p.first_box[2]) / 2 < HALF[0])
    report = tmp_path / "left.json"
    result = capture(
        str(composite), CaptureOptions(report=report, subject=str(left), max_frames=COMPOSITE_FRAMES // 2)
    )
    people = load_report(report)["people"]
    assert people["choice"] == str(left) and people["subject_id"] == left and people["people_seen"] == 2
    assert people["detector"].startswith("several people")
    assert_posed_over(result, "left")


def test_capture_of_frames_from_elsewhere_follows_the_person_at_a_point(
    composite: Path, tmp_path: Path
) -> None:
    with open_source(str(composite)) as video:
        source = FramesInMemory(list(itertools.islice(video, 40)), video.fps)
    report = tmp_path / "right.json"
    result = capture(source, CaptureOptions(report=report, subject="810,480"))
    assert load_report(report)["people"]["people_seen"] == 2 and len(result.motion.times) == 40
    assert_posed_over(result, "right")


def test_a_live_capture_follows_the_person_at_a_point(tmp_path: Path) -> None:
    # Played at its frame rate, as a camera delivers it: the first second's frames wait for the
    # choice and the calibration, and are dropped as late, as a live take's calibration frames
    # are; the rest are posed on the chosen person. 5 s: the composite played three times.
    video = write_composite(tmp_path / "live.mp4", COMPOSITE_FRAMES, plays=3)
    result = capture(str(video), CaptureOptions(report=tmp_path / "live.json", subject="270,480", live=True))
    assert result.report["physics"]["reference"] == "as it comes (live)"
    # (Each play starts the people back where they were 1.7 s before: a jump the tracker may
    # take for a new person, so two or more are seen.)
    assert result.report["input"]["frames"] >= 10 and result.report["people"]["people_seen"] >= 2
    assert_posed_over(result, "left")


@pytest.fixture(scope="module")
def sports2d_people() -> list:
    return people_per_frame(SPORTS2D, 200)[0]


# Read off the 1768x994 frames by eye: the man stands on the box (x 20-60 % of the width, his
# arms spread, above 50 % of the height) until he jumps off it at frame 159; the woman walks in
# on the grass from the right at frame 57, below 40 % of the height, until the tree by the left
# edge hides most of her (frame 180), and out of the picture by frame 200.
MAN_FRAMES, MAN_REGION = range(20, 159), ((0.2, 0.0), (0.6, 0.5))
WOMAN_FRAMES, WOMAN_REGION = range(60, 180), ((0.0, 0.40), (0.85, 1.0))


def _inside(keypoints, region) -> bool:
    (x0, y0), (x1, y1) = region
    xy = keypoints.image_xy[keypoints.confidence >= 0.5] / keypoints.image_size
    return bool(xy.size) and bool(np.all((xy >= (x0, y0)) & (xy <= (x1, y1))))


def test_sports2d_the_man_and_the_woman_each_followed(sports2d_people: list) -> None:
    # Their ids as `physcap people` would list them: the person first seen on the box, and the
    # one first seen on the grass after the first second.
    first = {}
    for frame, seen in sports2d_people:
        for person in seen:
            first.setdefault(person.id, (frame, person.keypoints))
    man = next(i for i, (f, k) in first.items() if f.index < 30 and _inside(k, MAN_REGION))
    woman = next(i for i, (f, k) in first.items() if 40 <= f.index <= 80 and _inside(k, WOMAN_REGION))
    items = [(frame, seen, 0.0, 0.0) for frame, seen in sports2d_people]
    for subject, frames, region in ((man, MAN_FRAMES, MAN_REGION), (woman, WOMAN_FRAMES, WOMAN_REGION)):
        follower = SubjectFollower(SubjectChoice.parse(str(subject)), (1768, 994))
        followed = [k for _, k, *_ in follower.follow(items, lambda: None)]
        # Followed on every frame the detector found the person (it misses the woman on 3 of
        # her frames, by the tree), and only ever where that person is.
        detected = [i for i in frames if any(_inside(p.keypoints, region) for p in sports2d_people[i][1])]
        assert len(detected) >= 0.95 * len(frames)
        assert all(has_person(followed[i]) for i in detected)
        assert all(_inside(k, region) for k in followed if has_person(k))


def test_a_limb_on_another_body_is_refused(composite_people: list) -> None:
    left = [next(p.keypoints for p in seen if side_of(p.keypoints) == "left") for _, seen in composite_people]
    right = [
        next(p.keypoints for p in seen if side_of(p.keypoints) == "right") for _, seen in composite_people
    ]
    guard = SameBody()
    assert all(guard.check(k) is k for k in left) and guard.refused == 0
    # The detector's mixture: one arm of the other person's (elbow and wrist), as the issue saw.
    arm = [MEDIAPIPE_33.names.index(n) for n in ("right_elbow", "right_wrist")]
    guard = SameBody()
    for index, (own, other) in enumerate(zip(left, right, strict=True)):
        if index == 40:
            xy = own.image_xy.copy()
            xy[arm] = other.image_xy[arm]
            mixed = type(own)(own.t, own.convention, xy, own.positions, own.confidence, own.image_size)
            assert not has_person(guard.check(mixed))
        else:
            assert guard.check(own) is own
    assert guard.refused == 1
    # A forearm twice as long as the person's own: no jump beyond a limb's reach, no bone
    # longer than any body's, but not this person's. The wrist alone is astray: it is dropped
    # and the frame kept.
    wrist, elbow = (MEDIAPIPE_33.names.index(n) for n in ("right_wrist", "right_elbow"))

    def dropped_with_a_stretched_forearm(guard: SameBody) -> list[int]:
        dropped = []
        for index, own in enumerate(left):
            given = own
            if index == 50:
                xy = own.image_xy.copy()
                xy[wrist] = xy[elbow] + 2.0 * (xy[wrist] - xy[elbow])
                given = type(own)(own.t, own.convention, xy, own.positions, own.confidence, own.image_size)
            checked = guard.check(given)
            assert has_person(checked)
            if checked.confidence[wrist] == 0.0 < own.confidence[wrist]:
                dropped.append(index)
                others = np.arange(len(own.confidence)) != wrist
                assert np.array_equal(checked.confidence[others], own.confidence[others])
        assert guard.refused == 0
        return dropped

    guard = SameBody()
    assert dropped_with_a_stretched_forearm(guard) == [50] and guard.dropped == 1
    assert dropped_with_a_stretched_forearm(SameBody(own_stretch=1e9)) == []  # that rule alone saw it
    # Left and right exchanged is no mixture (``ConsistentSides`` undoes it).
    mirror = [MEDIAPIPE_33.names.index(n) for n in _mirrored(MEDIAPIPE_33.names)]
    guard = SameBody()
    for index, own in enumerate(left):
        given = own
        if index == 40:
            given = type(own)(
                own.t,
                own.convention,
                own.image_xy[mirror],
                own.positions[mirror],
                own.confidence[mirror],
                own.image_size,
            )
        assert guard.check(given) is given


def _mirrored(names):
    from physcap.conventions import other_side

    return [other_side(n) for n in names]


def test_people_command_lists_both_and_draws_a_sheet(composite: Path, tmp_path: Path) -> None:
    sheet = tmp_path / "people.png"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "physcap",
            "people",
            str(composite),
            "--seconds",
            "0.5",
            "--sheet",
            str(sheet),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stdout.splitlines() if line.startswith("person ")]
    assert len(lines) == 2
    image = cv2.imread(str(sheet))
    assert image is not None and image.shape[1] == 2 * 480
    listed, _ = list_people(str(composite), 0.5)
    assert [p.id for p in listed] == [int(line.split()[1].rstrip(":")) for line in lines]


def test_bad_subjects_are_refused_in_one_line(composite: Path, tmp_path: Path) -> None:
    for text in ("0", "nobody", "1,2,3", "x,5", "nan,4"):
        with pytest.raises(ConfigError, match="--subject must be"):
            SubjectChoice.parse(text)
    report = tmp_path / "report.json"
    with pytest.raises(ConfigError, match="lies outside the 1080x960 image"):
        capture(str(composite), CaptureOptions(report=report, subject="2000,10"))
    with pytest.raises(ConfigError, match="--subject 540,20: nobody's box holds that point"):
        capture(str(composite), CaptureOptions(report=report, subject="540,20", max_frames=20))
    with pytest.raises(ConfigError, match=r"--subject 9: no person had that id .*ids seen: 1, 2"):
        capture(str(composite), CaptureOptions(report=report, subject="9", max_frames=20))
    assert list(tmp_path.iterdir()) == []
