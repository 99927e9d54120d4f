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
    running = ServerThread(settings_for(tiny_checkpoint, preprocess_workers=2)).start()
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
