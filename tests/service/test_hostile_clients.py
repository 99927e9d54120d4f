"""What a hostile client cannot do (issue 45, item 5), against one real server on loopback serving the tiny model:
break a session with camera parameters that do not fit its frames, or with a frame too small to use; make a
library's exception reach it as INTERNAL; hold a slot by dripping frames; and go uncounted.

Nothing here depends on timing. The sessions' time bounds are measured by a clock the test holds (HeldClock): a
bound fires when the test moves the clock past it, and a frame is judged by that clock when it arrives, so whichever
of the frame and the timer the server sees first, the outcome is the same. Sessions run in lock step.
"""

from __future__ import annotations

import asyncio
import io

import grpc
import httpx
import numpy as np
import pytest
from PIL import Image
from skimage import data as skdata

from service.decoding import MIN_IMAGE_SIDE
from service.engine import State
from service.grpc_stubs import pose_service_pb2 as pb
from tests.service.conftest import ServerThread, encode, grpc_request, grpc_stub, post_poses, settings_for, wait_for
from tests.service.test_stream import SAFETY_S, Lockstep

pytest.importorskip("cv2", reason="geometry needs OpenCV (`pip install -e .[serve]`)")

MAX_SESSIONS = 2
IDLE_S, WINDOW_S, MIN_FRAMES, MAX_SESSION_S = 30.0, 60.0, 3, 100.0
WIDTH, HEIGHT = 320, 240


class HeldClock:
    """The sessions' clock (service/session_time.py SessionClock), moved only by the test: `advance` wakes the
    server's timers, which then see the new time."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.seconds = 0.0
        self._moved = asyncio.Event()  # waited on in the server's loop only

    def now(self) -> float:
        return self.seconds

    async def sleep_until(self, when: float) -> None:
        while self.seconds < when:
            await self._moved.wait()

    def advance(self, seconds: float) -> None:
        self.seconds += seconds
        self.loop.call_soon_threadsafe(self._wake)

    def _wake(self) -> None:
        moved, self._moved = self._moved, asyncio.Event()
        moved.set()


@pytest.fixture(scope="module")
def views() -> list[bytes]:
    """Overlapping 320 x 240 views of one photo, 12 px apart (as tests/service/test_stream.py's)."""
    photo = skdata.astronaut()
    return [encode(photo[100:340, 40 + 12 * i : 360 + 12 * i], "JPEG", quality=90) for i in range(6)]


@pytest.fixture(scope="module")
def server(tiny_checkpoint):
    running = ServerThread(
        settings_for(
            tiny_checkpoint,
            stream_max_sessions=MAX_SESSIONS,
            stream_idle_timeout_s=IDLE_S,
            stream_rate_window_s=WINDOW_S,
            stream_rate_min_frames=MIN_FRAMES,
            stream_max_session_s=MAX_SESSION_S,
        )
    ).start()
    yield running
    running.stop()


@pytest.fixture(scope="module")
def stub(server):
    channel, stub = grpc_stub(server.grpc_target)
    yield stub
    channel.close()


@pytest.fixture
def clock(server, monkeypatch) -> HeldClock:
    held = HeldClock(server.loop)
    monkeypatch.setattr(server.server.sessions, "clock", held)
    return held


def _settings(server, monkeypatch, **bounds) -> None:
    """The running server's settings with other bounds, for the sessions that start after this."""
    monkeypatch.setattr(server.engine, "settings", server.engine.settings.model_copy(update=bounds))


def _free(server) -> bool:
    return server.server.sessions.active == 0


def _png(width: int, height: int) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(skdata.astronaut()[:height, :width]).save(buffer, format="PNG")
    return buffer.getvalue()


# Gap 1: camera parameters bounded against the frame, and no library's exception as INTERNAL.


@pytest.mark.parametrize(
    ("intrinsics", "fragment"),
    [
        ((280, 280, 1e30, 120), f"the principal point must lie inside the photo (0 <= cx <= {WIDTH}, 0 <= cy <= 240)"),
        ((280, 280, 160, -1), "the principal point must lie inside the photo"),
        ((1e30, 280, 160, 120), "fx and fy must be between 0.05 and 100 times the longer side (16 to 32000 px here"),
        ((280, 1e-30, 160, 120), "fx and fy must be between"),
        ((280, 280, float("inf"), 120), "every number must be finite"),
    ],
    ids=["huge cx", "negative cy", "huge fx", "tiny fy", "infinite cx"],
)
def test_intrinsics_that_do_not_fit_the_frame_are_refused_and_the_session_goes_on(stub, views, intrinsics, fragment):
    good = pb.Intrinsics(fx=280, fy=280, cx=160, cy=120)
    session = Lockstep(stub)
    assert session.send(views[0], geometry=True, intrinsics=good).status == pb.FRAME_STATUS_ADDED
    fx, fy, cx, cy = intrinsics
    bad = session.send(views[1], intrinsics=pb.Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy))
    assert bad.status == pb.FRAME_STATUS_REJECTED  # refused before any matching: poselib never sees them
    assert fragment in bad.status_message
    assert f"frame 1 has intrinsics fx={fx:g}" in bad.status_message
    assert f"which do not fit its {WIDTH} x {HEIGHT} pixels" in bad.status_message
    assert "(not added; the session goes on)" in bad.status_message
    after = session.send(views[1], intrinsics=good)
    assert (after.status, after.frame_index) == (pb.FRAME_STATUS_ADDED, 1), after.status_message
    assert session.close() == []
    assert session.call.code() == grpc.StatusCode.OK


def _fails_once(real, failed: list):
    """`real`, but raising as poselib does on a camera it cannot take, the first time it is called."""

    def fails_once(*args, **kwargs):
        if not failed:
            failed.append(True)
            raise RuntimeError("Unable to cast Python instance of type <class 'int'> to C++ type")
        return real(*args, **kwargs)

    return fails_once


def test_a_failure_inside_a_sessions_matching_degrades_that_frame_only(stub, views, monkeypatch):
    from model.multiview import view_graph

    failed: list = []  # the first pair fitted in this session: frame 1 with frame 0
    monkeypatch.setattr(view_graph, "poselib_pair", _fails_once(view_graph.poselib_pair, failed))
    session = Lockstep(stub)
    assert session.send(views[0], geometry=True).status == pb.FRAME_STATUS_ADDED
    broken = session.send(views[1])
    assert failed
    assert broken.status == pb.FRAME_STATUS_NOT_REACHED  # added, the model's answer alone, and it says why
    assert (broken.frame_index, broken.frame_count) == (1, 2)
    assert "frame 1 added, but its geometry failed (RuntimeError in the geometry)" in broken.status_message
    assert [image.geometry_reached for image in broken.poses.images] == [True, False]
    after = session.send(views[2])  # matched with frame 0 past the broken one: the session's graph is whole
    assert after.status == pb.FRAME_STATUS_ADDED, after.status_message
    assert [image.geometry_reached for image in after.poses.images] == [True, False, True]
    assert after.poses.images[2].geometry_inliers > 50
    assert session.close() == []
    assert session.call.code() == grpc.StatusCode.OK


def test_a_failure_inside_the_first_frames_features_leaves_the_model_answering(stub, views, monkeypatch):
    import service.geometry

    failed: list = []  # frame 0's features
    monkeypatch.setattr(service.geometry, "session_features", _fails_once(service.geometry.session_features, failed))
    session = Lockstep(stub)
    first = session.send(views[0], geometry=True)
    assert failed
    assert first.status == pb.FRAME_STATUS_ADDED  # the reference frame, whatever its features
    assert "frame 0 added as the reference, but its geometry failed (RuntimeError in the geometry)" in (
        first.status_message
    )
    later = session.send(views[1])  # nothing to match with: the model's answer, as for a blank frame
    assert later.status == pb.FRAME_STATUS_NOT_REACHED, later.status_message
    assert len(later.poses.images[1].hypotheses) == 5
    assert session.close() == []
    assert session.call.code() == grpc.StatusCode.OK


def _hypotheses(answer: dict) -> list[np.ndarray]:
    return [np.array([h["rotation"] for h in image["hypotheses"]]) for image in answer["images"]]


@pytest.mark.parametrize("where", ["matching", "guided ranking"])
def test_a_failure_inside_a_requests_geometry_answers_the_model_alone(server, stub, views, monkeypatch, where):
    import service.engine

    failed = []

    def fails(*args, **kwargs):
        failed.append(where)
        raise RuntimeError(f"the {where} failed")

    if where == "matching":
        monkeypatch.setattr(service.engine, "match_set_pair", fails)
    else:
        monkeypatch.setattr(server.engine.predictor, "predict_prepared", _failing_guidance(server, fails))
    photos = [("a.jpg", views[0]), ("b.jpg", views[2])]
    plain = post_poses(server.url, photos, top_k=3)
    degraded = post_poses(server.url, photos, top_k=3, geometry="on")
    assert degraded.status_code == 200, degraded.text
    assert failed == [where]  # the matches reached the failing step, which then failed
    assert [image["geometry_inliers"] for image in degraded.json()["images"]] == [None, None]  # no geometry in it
    for a, b in zip(_hypotheses(degraded.json()), _hypotheses(plain.json()), strict=True):
        assert np.allclose(a, b, atol=1e-5)  # the model's answer, as with geometry off
    request = grpc_request([views[0], views[2]], top_k=3)
    request.geometry = True
    answer = stub.EstimatePoses(request, timeout=SAFETY_S)
    assert not answer.images[1].HasField("geometry_inliers")
    assert failed == [where, where]


def _failing_guidance(server, fails):
    """predict_prepared that fails where it is asked to rank with the matches, as the guidance would."""
    real = server.engine.predictor.predict_prepared

    def predict_prepared(sets, top_k=5, geometry=None, photos_only=None):
        if geometry is not None and any(pairs is not None for pairs in geometry):
            fails()
        return real(sets, top_k, photos_only=photos_only)

    return predict_prepared


# Gap 2: a stated minimum frame size.


def test_a_photo_below_the_minimum_size_is_refused_on_every_interface(server, stub, views):
    narrow = _png(MIN_IMAGE_SIDE - 1, 200)
    refusal = f"image 1 is {MIN_IMAGE_SIDE - 1} x 200 pixels, below the minimum of {MIN_IMAGE_SIDE} pixels on each side"
    rest = post_poses(server.url, [("a.jpg", views[0]), ("narrow.png", narrow)])
    assert rest.status_code == 422
    assert rest.json()["error"]["code"] == "invalid_argument"
    assert refusal in rest.json()["error"]["message"]
    with pytest.raises(grpc.RpcError) as caught:
        stub.EstimatePoses(grpc_request([views[0], narrow]), timeout=SAFETY_S)
    assert caught.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert refusal in caught.value.details()
    session = Lockstep(stub)
    dot = session.send(_png(1, 1), geometry=True)
    assert (dot.status, dot.frame_count) == (pb.FRAME_STATUS_REJECTED, 0)
    assert f"frame 0 is 1 x 1 pixels, below the minimum of {MIN_IMAGE_SIDE} pixels" in dot.status_message
    assert session.send(views[0]).status == pb.FRAME_STATUS_ADDED  # the session goes on
    assert session.close() == []
    smallest = post_poses(server.url, [("a.jpg", views[0]), ("b.png", _png(MIN_IMAGE_SIDE, MIN_IMAGE_SIDE))])
    assert smallest.status_code == 200, smallest.text
    limits = httpx.get(server.url + "/v1/model", timeout=SAFETY_S).json()["limits"]
    assert limits["min_image_side"] == MIN_IMAGE_SIDE


# Gap 3: a session's length and its slowest useful frame rate.


def test_a_slow_drip_session_is_ended_at_its_slowest_rate(server, stub, views, clock):
    session = Lockstep(stub)
    for i in range(MIN_FRAMES):  # a frame every 29 s: each inside the idle timeout of 30 s
        if i:
            clock.advance(IDLE_S - 1)
        assert session.send(views[i]).status == pb.FRAME_STATUS_ADDED
    clock.advance(IDLE_S - 1)  # 87 s: only 2 frames followed frame 0 in its 60 s window
    error = session.error()
    assert error.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    assert f"fewer than {MIN_FRAMES} frames in {WINDOW_S:g} s" in error.details()
    assert "ADEN_STREAM_RATE_MIN_FRAMES" in error.details()
    assert wait_for(lambda: _free(server))


def test_a_session_is_ended_at_its_length_bound_however_it_streams(server, stub, views, clock, monkeypatch):
    _settings(server, monkeypatch, stream_rate_min_frames=1)  # the rate's floor out of the way
    session = Lockstep(stub)
    for i in range(5):  # at 0, 25, 50, 75 and 99 s: in time for every other bound
        if i:
            clock.advance(25 if i < 4 else 24)
        assert session.send(views[i % 2]).frame_count == i + 1
    clock.advance(2)  # 101 s
    session.put(views[1])  # after the bound: ended, whether the frame or the timer is seen first
    error = session.error()
    assert error.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    assert f"reached its limit of {MAX_SESSION_S:g} s (ADEN_STREAM_MAX_SESSION_S)" in error.details()
    assert wait_for(lambda: _free(server))


# Gap 4: refusals and every session's end status in a real scrape.


def test_refused_and_ended_sessions_are_counted_in_a_real_scrape(server, stub, views, clock, monkeypatch):
    import service.grpc_service

    ended, refused = "aden_stream_sessions_ended", "aden_stream_sessions_refused"

    def counts() -> dict[str, float]:
        families = server.metrics()
        out = {dict(labels)["code"]: v for (name, labels), v in families[ended].items() if name.endswith("_total")}
        for (name, labels), value in families[refused].items():
            if name.endswith("_total"):
                out[f"refused {dict(labels)['reason']}"] = value
        out["started"] = families["aden_stream_sessions"][("aden_stream_sessions_total", ())]
        return out

    assert wait_for(lambda: _free(server))
    before = counts()
    open_ = [Lockstep(stub) for _ in range(MAX_SESSIONS)]
    for session in open_:
        session.send(views[0])
    full = Lockstep(stub)
    full.put(views[0])
    assert full.error().code() == grpc.StatusCode.RESOURCE_EXHAUSTED  # refused: never started
    assert open_[0].close() == []  # OK
    open_[1].call.cancel()  # CANCELLED
    assert wait_for(lambda: _free(server))

    idle = Lockstep(stub)
    idle.send(views[0])
    clock.advance(IDLE_S + 1)
    assert idle.error().code() == grpc.StatusCode.DEADLINE_EXCEEDED
    bad_option = Lockstep(stub)
    bad_option.put(views[0], top_k=server.engine.info.num_hypotheses + 1)
    assert bad_option.error().code() == grpc.StatusCode.INVALID_ARGUMENT
    _settings(server, monkeypatch, stream_max_frames=2)
    too_long = Lockstep(stub)
    too_long.send(views[0])
    too_long.send(views[1])
    too_long.put(views[2])
    assert too_long.error().code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    with monkeypatch.context() as patched:
        patched.setattr(service.grpc_service, "decode_frame", lambda *args: 1 / 0)  # a bug of the server's own
        broken = Lockstep(stub)
        broken.put(views[0])
        assert broken.error().code() == grpc.StatusCode.INTERNAL
    with monkeypatch.context() as patched:
        patched.setattr(server.engine, "state", State.DRAINING)
        draining = Lockstep(stub)
        draining.put(views[0])
        assert draining.error().code() == grpc.StatusCode.UNAVAILABLE  # refused: never started

    expected = {
        "OK": 1,
        "CANCELLED": 1,
        "DEADLINE_EXCEEDED": 1,
        "INVALID_ARGUMENT": 1,
        "RESOURCE_EXHAUSTED": 1,
        "INTERNAL": 1,
        "UNAVAILABLE": 0,
        "refused no_slot": 1,
        "refused unavailable": 1,
        "started": 6,
    }
    assert wait_for(lambda: _free(server))
    after = counts()
    assert {key: after[key] - before[key] for key in expected} == expected
    assert (
        sum(after[code] - before[code] for code in expected if code.isupper()) == after["started"] - before["started"]
    )
