"""One thread loads, warms up and runs the model (service/model_thread.py); decodes wait out its calls."""

from __future__ import annotations

import threading

from model.inference import PosePredictor
from service import server as server_module
from tests.service.conftest import ServerThread, post_poses, settings_for


def test_the_model_is_loaded_warmed_up_and_run_on_one_thread(tiny_checkpoint, photos, monkeypatch):
    threads: dict[str, set[str]] = {"load": set(), "predict": set()}
    load_model, predict = server_module.load_model, PosePredictor.predict_prepared

    def recording_load(settings):
        threads["load"].add(threading.current_thread().name)
        return load_model(settings)

    def recording_predict(self, *args, **kwargs):
        threads["predict"].add(threading.current_thread().name)
        return predict(self, *args, **kwargs)

    monkeypatch.setattr(server_module, "load_model", recording_load)
    monkeypatch.setattr(PosePredictor, "predict_prepared", recording_predict)
    running = ServerThread(settings_for(tiny_checkpoint, preprocess_workers=2, model_lanes=1)).start()
    try:
        assert len(threads["predict"]) == 1  # the warm-up
        for _ in range(2):
            response = post_poses(
                running.url, [("a", photos["chelsea.jpg"]), ("b", photos["left.png"]), ("c", photos["coffee.jpg"])]
            )
            assert response.status_code == 200, response.text
    finally:
        running.stop()
    assert threads["load"] == threads["predict"]
    assert len(threads["predict"]) == 1
    assert next(iter(threads["predict"])).startswith("aden-model")


def test_without_the_gate_the_server_answers_alike(tiny_checkpoint, photos):
    images = [("a", photos["chelsea.jpg"]), ("b", photos["left.png"])]
    answers = []
    for gate in (None, False):  # None: the default, on for a model on the CPU
        running = ServerThread(settings_for(tiny_checkpoint, cpu_gate=gate)).start()
        try:
            assert (running.engine.gate is not None) == (gate is None)
            response = post_poses(running.url, images)
            assert response.status_code == 200, response.text
            answers.append([image["hypotheses"][0]["rotation"] for image in response.json()["images"]])
        finally:
            running.stop()
    assert answers[0] == answers[1]


def test_two_lanes_answer_as_one_and_only_the_loading_thread_runs_wide(tiny_checkpoint, photos, monkeypatch):
    from concurrent.futures import ThreadPoolExecutor

    import torch

    calls: list[tuple[str, int]] = []
    predict = PosePredictor.predict_prepared

    def recording_predict(self, *args, **kwargs):
        calls.append((threading.current_thread().name, torch.get_num_threads()))
        return predict(self, *args, **kwargs)

    monkeypatch.setattr(PosePredictor, "predict_prepared", recording_predict)
    images = [("a", photos["chelsea.jpg"]), ("b", photos["left.png"]), ("c", photos["coffee.jpg"])]
    answers = {}
    for lanes in (1, 2):
        calls.clear()
        running = ServerThread(settings_for(tiny_checkpoint, threads=2, model_lanes=lanes)).start()
        try:
            assert running.engine.batcher.lanes == lanes
            with ThreadPoolExecutor(8) as pool:  # enough at once that batches queue up beside a running one
                responses = list(pool.map(post_poses, [running.url] * 16, [images] * 16))
        finally:
            running.stop()
        assert all(r.status_code == 200 for r in responses), [r.text for r in responses if r.status_code != 200]
        answers[lanes] = [[i["hypotheses"][0]["rotation"] for i in r.json()["images"]] for r in responses]
    threads = {name for name, _ in calls}
    assert threads == {"aden-model_0", "aden-model-lane1_0"}  # both lanes ran
    assert {name for name, count in calls if count > 1} == {"aden-model_0"}  # only the loading thread runs wide
    assert {count for name, count in calls if name != "aden-model_0"} == {1}
    # One thread or two: the same answers, up to float summation order.
    for one, two in zip(answers[1], answers[2], strict=True):
        assert torch.allclose(torch.tensor(one), torch.tensor(two), atol=1e-4)
