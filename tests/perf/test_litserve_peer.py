"""The LitServe peer of `make performance`: it answers as `aden serve` does, and `aden loadtest --peer` alternates
the two (real servers on loopback, the tiny model)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from model.aden import ADen
from model.checkpoint import save_checkpoint
from model.cli import main
from model.config import tiny
from perf.local_servers import PeerServer, group_alive
from tests.service.conftest import ServerThread, post_poses, settings_for
from tests.service.conftest import photos as photos  # noqa: PLC0414 - the fixture, here too


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("weights") / "tiny.safetensors", ADen(tiny().model))


@pytest.fixture
def peer_env(checkpoint, monkeypatch):
    # The peer and the bare call read the service's settings from the environment, as `aden serve` does.
    monkeypatch.setenv("ADEN_CHECKPOINT", str(checkpoint))
    monkeypatch.setenv("ADEN_THREADS", "1")


def _rotations(answer: dict) -> list[np.ndarray]:
    return [np.array([h["rotation"] for h in image["hypotheses"]]) for image in answer["images"]]


@pytest.mark.slow  # the default suite's 6-minute budget; `make test-slow` runs it
def test_the_peer_answers_as_aden_serve_does(checkpoint, peer_env, photos):
    images = [("a", photos["chelsea.jpg"]), ("b", photos["left.png"]), ("c", photos["coffee.jpg"])]
    running = ServerThread(settings_for(checkpoint)).start()
    try:
        ours = post_poses(running.url, images, top_k=3)
    finally:
        running.stop()
    peer = PeerServer("litserve")
    try:
        peer.wait_ready()
        theirs = post_poses(peer.url, images, top_k=3)
    finally:
        peer.stop()
    assert not group_alive(peer.process.pid)  # LitServe's worker processes stopped with it
    assert ours.status_code == theirs.status_code == 200, theirs.text
    ours_json, theirs_json = ours.json(), theirs.json()
    assert set(ours_json) == set(theirs_json)  # the same schema
    assert [len(r) for r in _rotations(ours_json)][1:] == [3, 3]  # image 1 is the reference: its identity alone
    for a, b in zip(_rotations(ours_json), _rotations(theirs_json), strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, atol=1e-5)


# ~30 s (two servers, alternated): the peer's answers are checked in the default run
# (test_the_peer_answers_as_aden_serve_does); this is the benchmark's harness, run by make test-slow.
@pytest.mark.slow
def test_loadtest_alternates_aden_serve_and_the_peer(checkpoint, peer_env, tmp_path):
    out = tmp_path / "peer.json"
    code = main(
        ["loadtest", "--serve", "--serve-args", f"--checkpoint {checkpoint} --threads 1", "--peer", "litserve",
         "--rounds", "1", "--concurrency", "1", "--requests", "4", "--duration", "20", "--warmup", "1",
         "--views", "3", "--size", "320x240", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    document = json.loads(out.read_text())
    assert document["meta"]["peer"] == "litserve"
    rows = document["levels"]
    assert [(r["server_name"], r["round"]) for r in rows] == [("aden", 0), ("litserve", 0)]
    for row in rows:
        assert row["requests"] == row["ok"] == 4, row["errors"]
        assert row["answer_timing_ms"]["inference"] > 0
    assert rows[0]["bare_call"]["views"] == 3
    assert rows[0]["bare_call"]["median_ms"] > 0
    assert "server" in rows[0]
    assert "server" not in rows[1]
