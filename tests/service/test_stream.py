"""Capture sessions (issue 30, gRPC StreamPoses) against one real server on loopback serving the tiny model, with
geometry on real photos: overlapping 320 x 240 views cut from skimage's astronaut photo, a few pixels apart.

Every test drives the session in lock step (one frame, then its answer), so nothing depends on timing: where a test
needs the server inside a frame (a client cancelling mid-frame), it holds the model call with an event it controls.
"""

from __future__ import annotations

import asyncio
import math
import queue
import threading

import grpc
import numpy as np
import pytest
from skimage import data as skdata

from model.cli import main
from service.client import AsyncGrpcClient, GrpcClient, PoseServiceError
from service.engine import State
from service.grpc_stubs import pose_service_pb2 as pb
from tests.service.conftest import ServerThread, encode, grpc_request, grpc_stub, settings_for, wait_for

pytest.importorskip("cv2", reason="geometry needs OpenCV (`pip install -e .[serve]`)")

KEY = "stream-test-key-0123456789"
AUTH = (("x-api-key", KEY),)
MAX_FRAMES = 5
MAX_SESSIONS = 2
FRAME_BYTES = 200_000
SAFETY_S = 600  # a deadline that only stops a broken test from hanging; no ordering depends on it (a walk-around
# of SIFT at 640 px took over 60 s on 2 cores loaded by a training run)


@pytest.fixture(scope="module")
def views() -> list[bytes]:
    """Five overlapping views of one photo, 12 px apart."""
    photo = skdata.astronaut()
    return [encode(photo[100:340, 40 + 12 * i : 360 + 12 * i], "JPEG", quality=90) for i in range(5)]


@pytest.fixture(scope="module")
def black() -> bytes:
    return encode(np.zeros((240, 320, 3), dtype=np.uint8), "JPEG")


@pytest.fixture(scope="module")
def server(tiny_checkpoint):
    running = ServerThread(
        settings_for(
            tiny_checkpoint,
            api_keys=(KEY,),
            stream_max_frames=MAX_FRAMES,
            stream_max_sessions=MAX_SESSIONS,
            stream_max_frame_bytes=FRAME_BYTES,
        )
    ).start()
    yield running
    running.stop()


@pytest.fixture(scope="module")
def stub(server):
    channel, stub = grpc_stub(server.grpc_target)
    yield stub
    channel.close()


def _slots(server):
    return server.server.sessions


def _frame(data: bytes, **fields) -> pb.StreamPosesRequest:
    return pb.StreamPosesRequest(image=pb.InputImage(data=data), **fields)


class Lockstep:
    """A session driven one frame at a time: `send` puts a message on the stream and returns its answer."""

    def __init__(self, stub, metadata=AUTH) -> None:
        self._messages: queue.Queue = queue.Queue()
        self.call = stub.StreamPoses(iter(self._messages.get, None), metadata=metadata, timeout=SAFETY_S)

    def put(self, data: bytes, **fields) -> None:
        self._messages.put(_frame(data, **fields))

    def send(self, data: bytes, **fields) -> pb.StreamPosesResponse:
        self.put(data, **fields)
        return next(self.call)

    def close(self) -> list[pb.StreamPosesResponse]:
        """Ends the client's side; the rest of the answers (none, in lock step) once the server ended the call."""
        self._messages.put(None)
        return list(self.call)

    def error(self) -> grpc.RpcError:
        with pytest.raises(grpc.RpcError) as caught:
            next(self.call)
        return caught.value


def _angle_deg(flat) -> float:
    r = np.asarray(flat, dtype=np.float64).reshape(3, 3)
    return math.degrees(math.acos(np.clip((np.trace(r) - 1) / 2, -1, 1)))


def test_a_walk_around_answers_every_frame_after_each_one(stub, views):
    session = Lockstep(stub)
    angles = []
    for i, view in enumerate(views):
        # The options of the first message hold for the session: later ones (top_k 7, geometry off) are ignored.
        fields = {"top_k": 3, "geometry": True} if i == 0 else {"top_k": 7, "geometry": False}
        answer = session.send(view, **fields)
        assert answer.status == pb.FRAME_STATUS_ADDED, answer.status_message
        assert (answer.frame_index, answer.frame_count) == (i, i + 1)
        assert i in answer.changed_frames
        images = answer.poses.images
        assert [image.index for image in images] == list(range(i + 1))
        assert len(images[0].hypotheses) == 1  # frame 0: the identity pose, probability 1
        assert np.allclose(np.reshape(images[0].hypotheses[0].rotation, (3, 3)), np.eye(3), atol=1e-6)
        assert images[0].hypotheses[0].probability == pytest.approx(1.0)
        assert all(image.HasField("geometry_reached") and image.geometry_reached for image in images)
        assert all(len(image.hypotheses) == 3 for image in images[1:])
        assert all(image.geometry_inliers > 50 for image in images[1:])
        assert answer.poses.HasField("confidence")
        assert answer.poses.timing.total_seconds > 0
        if i:
            assert f"frame {i} added: matched with frames" in answer.status_message
            angles.append(_angle_deg(images[i].hypotheses[0].rotation))
    # Views shifted within one photo are what a camera moving sideways past a plane sees: the matches' averaged
    # rotation, near the identity, tops every frame's answer (the tiny model's own hypotheses are random).
    assert max(angles) < 2.0
    assert session.close() == []
    assert session.call.code() == grpc.StatusCode.OK
    assert dict(session.call.trailing_metadata())["x-request-id"]


def test_geometry_off_gives_the_model_answer_for_each_pair_with_the_first(stub, views):
    session = Lockstep(stub)
    first = session.send(views[0])  # geometry off, top_k 0 (the default, 5)
    assert first.status == pb.FRAME_STATUS_ADDED
    answers = [session.send(view, geometry=True, top_k=2) for view in views[1:3]]  # ignored: not the first message
    assert session.close() == []
    for i, answer in enumerate(answers, start=1):
        assert answer.status == pb.FRAME_STATUS_ADDED
        assert list(answer.changed_frames) == [i]
        images = answer.poses.images
        assert not any(image.HasField("geometry_reached") or image.HasField("geometry_inliers") for image in images)
        assert all(len(image.hypotheses) == 5 for image in images[1:])
    # Each frame's answer is what EstimatePoses answers for [frame 0, frame i], encoded the same way.
    last = answers[-1].poses.images
    for i in (1, 2):
        unary = stub.EstimatePoses(grpc_request([views[0], views[i]]), metadata=AUTH, timeout=SAFETY_S).images[1]
        got = last[i]
        assert len(got.hypotheses) == len(unary.hypotheses)
        for a, b in zip(got.hypotheses, unary.hypotheses, strict=True):
            assert np.allclose(a.rotation, b.rotation, atol=1e-5)
            assert a.probability == pytest.approx(b.probability, abs=1e-5)
        assert got.mass_within_15deg == pytest.approx(unary.mass_within_15deg, abs=1e-5)
        assert len(got.modes) == len(unary.modes)


def test_a_blank_frame_is_added_but_not_reached(stub, views, black):
    session = Lockstep(stub)
    session.send(views[0], geometry=True)
    blank = session.send(black)
    assert blank.status == pb.FRAME_STATUS_NOT_REACHED
    assert (blank.frame_index, blank.frame_count) == (1, 2)
    assert "do not connect it to frame 0" in blank.status_message
    assert blank.poses.images[1].geometry_reached is False
    assert blank.poses.images[1].geometry_inliers == 0
    after = session.send(views[1])  # matched with frame 0 past the blank one
    assert after.status == pb.FRAME_STATUS_ADDED, after.status_message
    assert [image.geometry_reached for image in after.poses.images] == [True, False, True]
    assert session.close() == []


def test_a_frame_of_another_scene_is_not_reached_and_the_session_keeps_its_frames(stub, views):
    other = encode(skdata.coffee()[:240, :320], "JPEG", quality=90)  # a real photo the walk never sees
    session = Lockstep(stub)
    session.send(views[0], geometry=True)
    before = session.send(views[1])
    assert before.status == pb.FRAME_STATUS_ADDED, before.status_message
    stranger = session.send(other)
    assert stranger.status == pb.FRAME_STATUS_NOT_REACHED, stranger.status_message
    assert [image.geometry_reached for image in stranger.poses.images] == [True, True, False]
    # Frame 1's pose is untouched by a frame that matches nothing.
    assert list(stranger.poses.images[1].hypotheses[0].rotation) == list(before.poses.images[1].hypotheses[0].rotation)
    after = session.send(views[2])
    assert after.status == pb.FRAME_STATUS_ADDED, after.status_message
    assert [image.geometry_reached for image in after.poses.images] == [True, True, False, True]
    assert session.close() == []


def test_a_duplicate_of_the_last_frame_is_rejected(stub, views):
    session = Lockstep(stub)
    session.send(views[0])
    duplicate = session.send(views[0])
    assert duplicate.status == pb.FRAME_STATUS_REJECTED
    assert "duplicate of frame 0" in duplicate.status_message
    assert (duplicate.frame_index, duplicate.frame_count, list(duplicate.changed_frames)) == (1, 1, [])
    assert len(duplicate.poses.images) == 1
    assert session.send(views[1]).frame_index == 1
    assert session.close() == []


def test_undecodable_and_empty_frames_are_rejected_and_the_next_good_one_goes_on(stub, views):
    session = Lockstep(stub)
    garbage = session.send(b"this is not a photo at all", geometry=True, top_k=2)  # a bad first frame
    assert garbage.status == pb.FRAME_STATUS_REJECTED
    assert (garbage.frame_index, garbage.frame_count, len(garbage.poses.images)) == (0, 0, 0)
    assert "frame 0 is not JPEG, PNG or WebP" in garbage.status_message
    first = session.send(views[0])  # the next good frame becomes frame 0, with the first message's options
    assert (first.status, first.frame_index, first.frame_count) == (pb.FRAME_STATUS_ADDED, 0, 1)
    truncated = session.send(views[1][: len(views[1]) // 3])
    assert truncated.status == pb.FRAME_STATUS_REJECTED
    assert "could not be decoded" in truncated.status_message
    empty = session.send(b"")
    assert (empty.status, empty.frame_index) == (pb.FRAME_STATUS_REJECTED, 1)
    assert "empty" in empty.status_message
    good = session.send(views[1])
    assert (good.status, good.frame_index, good.frame_count) == (pb.FRAME_STATUS_ADDED, 1, 2)
    assert len(good.poses.images[1].hypotheses) == 2
    assert good.poses.images[1].geometry_reached
    assert session.close() == []


def test_a_frame_over_the_byte_limit_is_rejected(stub, views):
    session = Lockstep(stub)
    session.send(views[0])
    large = session.send(views[1] + bytes(FRAME_BYTES))
    assert large.status == pb.FRAME_STATUS_REJECTED
    assert f"over the limit of {FRAME_BYTES}" in large.status_message
    assert session.send(views[1]).status == pb.FRAME_STATUS_ADDED
    assert session.close() == []


def test_intrinsics_that_are_not_valid_reject_the_frame(stub, views):
    session = Lockstep(stub)
    session.send(views[0], geometry=True, intrinsics=pb.Intrinsics(fx=280, fy=280, cx=160, cy=120))
    bad = session.send(views[1], intrinsics=pb.Intrinsics(fx=0, fy=280, cx=160, cy=120))
    assert bad.status == pb.FRAME_STATUS_REJECTED
    assert "fx and fy must be between 0.05 and 100 times the longer side (16 to 32000 px here" in bad.status_message
    good = session.send(views[1], intrinsics=pb.Intrinsics(fx=280, fy=280, cx=160, cy=120))
    assert good.status == pb.FRAME_STATUS_ADDED, good.status_message
    assert session.close() == []


def test_a_frame_past_the_session_limit_ends_the_stream(stub, views, server):
    session = Lockstep(stub)
    for i in range(MAX_FRAMES):
        assert session.send(views[i % 2]).frame_count == i + 1  # alternating: no frame repeats the one before
    session.put(views[MAX_FRAMES % 2])
    error = session.error()
    assert error.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert f"limit of {MAX_FRAMES} frames" in error.details()
    assert wait_for(lambda: _slots(server).active == 0)


def test_a_session_of_rejected_frames_ends_at_the_frame_limit(stub, server):
    session = Lockstep(stub)
    for i in range(MAX_FRAMES):
        assert session.send(b"not a photo %d" % i).status == pb.FRAME_STATUS_REJECTED
    session.put(b"not a photo either")
    error = session.error()
    assert error.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert f"{MAX_FRAMES} rejected frames" in error.details()


def test_a_session_past_the_server_limit_is_refused(stub, views, server):
    assert wait_for(lambda: _slots(server).active == 0)
    open_ = [Lockstep(stub) for _ in range(MAX_SESSIONS)]
    for session in open_:
        session.send(views[0])  # answered: the session holds its slot
    refused = Lockstep(stub)
    refused.put(views[0])
    error = refused.error()
    assert error.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert f"limit of {MAX_SESSIONS} capture sessions" in error.details()
    assert dict(error.trailing_metadata()).get("retry-after") == "1"
    for session in open_:
        assert session.close() == []
    assert _slots(server).active == 0  # each slot is freed before its call ends
    again = Lockstep(stub)
    assert again.send(views[0]).status == pb.FRAME_STATUS_ADDED
    assert again.close() == []


def test_a_client_that_cancels_mid_frame_frees_its_slot(stub, views, server, monkeypatch):
    engine = server.engine
    entered, cancelled = threading.Event(), threading.Event()

    async def held(*args, **kwargs):  # the model call of frame 1, held until the client goes away
        entered.set()
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            cancelled.set()
            raise

    monkeypatch.setattr(engine, "model_pair", held)
    session = Lockstep(stub)
    session.send(views[0], geometry=True)
    session.put(views[1])
    assert entered.wait(SAFETY_S)
    assert _slots(server).active == 1
    session.call.cancel()
    assert cancelled.wait(SAFETY_S)  # the frame's work was dropped
    assert wait_for(lambda: _slots(server).active == 0 and engine.in_flight == 0)
    monkeypatch.undo()
    assert len(stub.EstimatePoses(grpc_request(views[:2]), metadata=AUTH, timeout=SAFETY_S).images) == 2
    again = Lockstep(stub)
    again.send(views[0])
    assert again.send(views[1]).frame_count == 2
    assert again.close() == []


def test_no_frame_within_the_idle_timeout_ends_the_session(stub, server, monkeypatch):
    # The running server's settings with a short idle timeout: the test waits for the server to end the stream.
    short = server.engine.settings.model_copy(update={"stream_idle_timeout_s": 0.2})
    monkeypatch.setattr(server.engine, "settings", short)
    session = Lockstep(stub)
    error = session.error()
    assert error.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    assert "no frame arrived within 0.2 s" in error.details()
    assert "ADEN_STREAM_IDLE_TIMEOUT_S" in error.details()
    assert wait_for(lambda: _slots(server).active == 0)


@pytest.mark.parametrize("state", [State.STARTING, State.DRAINING])
def test_sessions_are_refused_while_starting_or_draining(stub, views, server, monkeypatch, state):
    monkeypatch.setattr(server.engine, "state", state)
    session = Lockstep(stub)
    session.put(views[0])
    assert session.error().code() == grpc.StatusCode.UNAVAILABLE


def test_a_drain_ends_an_open_session(tiny_checkpoint, views):
    running = ServerThread(settings_for(tiny_checkpoint)).start()
    channel, own = grpc_stub(running.grpc_target)
    session = Lockstep(own, metadata=())
    assert session.send(views[0]).status == pb.FRAME_STATUS_ADDED
    stopping = threading.Thread(target=running.stop)
    stopping.start()  # SIGTERM's path: the session, waiting for its next frame, is ended by the server
    error = session.error()
    stopping.join(SAFETY_S)
    channel.close()
    assert error.code() == grpc.StatusCode.UNAVAILABLE
    assert "shutting down" in error.details()
    assert not stopping.is_alive()


def test_the_stream_needs_an_api_key(stub, views):
    session = Lockstep(stub, metadata=())
    session.put(views[0])
    error = session.error()
    assert error.code() == grpc.StatusCode.UNAUTHENTICATED


def test_bad_options_and_malformed_messages_end_the_stream(stub, views, server):
    session = Lockstep(stub)
    session.put(views[0], top_k=server.engine.info.num_hypotheses + 1)
    error = session.error()
    assert error.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "top_k must be between 1 and M" in error.details()
    channel = grpc.insecure_channel(server.grpc_target)
    raw = channel.stream_stream("/pose.v1.PoseService/StreamPoses", request_serializer=None)
    with pytest.raises(grpc.RpcError) as caught:
        list(raw(iter([b"\xff\xff\xff not protobuf"]), metadata=AUTH, timeout=SAFETY_S))
    channel.close()
    assert caught.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "not a valid pose.v1.StreamPosesRequest" in caught.value.details()


def test_the_session_metrics_in_a_real_scrape(stub, views, black, server):
    def sample(family, name, **labels):
        return server.sample(family, name, **labels)

    frames = "aden_stream_frames"
    before = {
        "sessions": sample("aden_stream_sessions", "aden_stream_sessions_total"),
        "added": sample(frames, "aden_stream_frames_total", status="added"),
        "not_reached": sample(frames, "aden_stream_frames_total", status="not_reached"),
        "rejected": sample(frames, "aden_stream_frames_total", status="rejected"),
        "latency": sample("aden_stream_frame_duration_seconds", "aden_stream_frame_duration_seconds_count"),
        "lengths": sample("aden_stream_session_frames", "aden_stream_session_frames_count"),
        "length_sum": sample("aden_stream_session_frames", "aden_stream_session_frames_sum"),
    }
    session = Lockstep(stub)
    session.send(views[0], geometry=True)
    assert sample("aden_stream_sessions_active", "aden_stream_sessions_active") == 1
    session.send(b"garbage")
    session.send(black)
    assert session.close() == []
    assert sample("aden_stream_sessions", "aden_stream_sessions_total") == before["sessions"] + 1
    assert sample("aden_stream_sessions_active", "aden_stream_sessions_active") == 0
    assert sample(frames, "aden_stream_frames_total", status="added") == before["added"] + 1
    assert sample(frames, "aden_stream_frames_total", status="not_reached") == before["not_reached"] + 1
    assert sample(frames, "aden_stream_frames_total", status="rejected") == before["rejected"] + 1
    latency = "aden_stream_frame_duration_seconds"
    assert sample(latency, f"{latency}_count") == before["latency"] + 3
    assert sample(latency, f"{latency}_sum") > 0
    lengths = "aden_stream_session_frames"
    assert sample(lengths, f"{lengths}_count") == before["lengths"] + 1
    assert sample(lengths, f"{lengths}_sum") == before["length_sum"] + 2


def test_the_client_streams_a_folder_and_a_video(server, views, black, tmp_path, capsys):
    folder = tmp_path / "walk"
    folder.mkdir()
    for i, data in enumerate([views[0], b"broken", views[1], views[2]]):
        (folder / f"frame{i:02d}.jpg").write_bytes(data)
    with GrpcClient(server.grpc_target, metadata=dict(AUTH)) as client:
        updates = list(client.stream(folder, top_k=2, geometry=True))
    assert [u.status for u in updates] == ["added", "rejected", "added", "added"]
    assert [u.name for u in updates] == [f"frame{i:02d}.jpg" for i in range(4)]
    final = updates[-1].estimate
    assert [image.name for image in final.images] == ["frame00.jpg", "frame02.jpg", "frame03.jpg"]
    assert all(image.geometry_reached for image in final.images)
    assert len(final.images[2].hypotheses) == 2

    async def stream_async():
        async with AsyncGrpcClient(server.grpc_target, metadata=dict(AUTH)) as client:
            return [u async for u in client.stream([views[0], views[1]])]

    assert [u.frame_count for u in asyncio.run(stream_async())] == [1, 2]

    with GrpcClient(server.grpc_target, metadata=dict(AUTH)) as client, pytest.raises(PoseServiceError) as caught:
        list(client.stream([views[i % 2] for i in range(MAX_FRAMES + 1)]))
    assert caught.value.code == "overloaded"

    import cv2

    video = tmp_path / "walk.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 5, (320, 240))
    for data in views[:3]:
        writer.write(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR))
    writer.release()
    argv = ["estimate", "--stream", str(video), "--target", server.grpc_target, "--api-key", KEY, "--geometry"]
    assert main([*argv, "--top-k", "2"]) == 0
    out = capsys.readouterr().out
    for i in range(3):
        assert f"walk.avi#{i:05d}" in out
    assert out.count(" added ") == 3
    assert "set confidence" in out  # the final table, as the unary command prints it


def test_every_frame_answers_the_box_its_crop_was_drawn_around(stub, views):
    session = Lockstep(stub)
    box = pb.Box(x0=20, y0=30, x1=200, y1=220)
    session._messages.put(pb.StreamPosesRequest(image=pb.InputImage(data=views[0], box=box)))
    first = next(session.call)
    assert first.status == pb.FRAME_STATUS_ADDED
    second = session.send(views[1])
    session.close()
    frame0, frame1 = second.poses.images
    assert frame0.box_source == pb.BOX_SOURCE_CLIENT
    assert (frame0.box.x0, frame0.box.y0, frame0.box.x1, frame0.box.y1) == (20, 30, 200, 220)
    # No box sent: the server's finder (or, finding nothing, the centred square) placed the crop.
    assert frame1.box_source in (pb.BOX_SOURCE_FOUND, pb.BOX_SOURCE_CENTRE)
    assert 0 <= frame1.box.x0 < frame1.box.x1 <= 320
    assert 0 <= frame1.box.y0 < frame1.box.y1 <= 240
