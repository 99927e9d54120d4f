"""The CPU gate: decodes wait while a model call runs or waits; a model call waits for the decodes in progress."""

from __future__ import annotations

import threading
import time

from service.cpu_gate import CpuGate

SAFETY_S = 60.0  # a section is left when the test says so, not when a busy machine makes this run out


def _in_thread(gate_section, entered: threading.Event, release: threading.Event) -> threading.Thread:
    def body() -> None:
        with gate_section():
            entered.set()
            release.wait(SAFETY_S)

    thread = threading.Thread(target=body, daemon=True)
    thread.start()
    return thread


def _until(predicate, timeout: float = SAFETY_S) -> bool:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def test_a_decode_waits_for_the_running_model_call():
    gate = CpuGate()
    model_in, model_done = threading.Event(), threading.Event()
    model = _in_thread(gate.model, model_in, model_done)
    assert model_in.wait(SAFETY_S)
    decode_in, decode_done = threading.Event(), threading.Event()
    decode = _in_thread(gate.decode, decode_in, decode_done)
    assert not decode_in.wait(0.3)  # held back while the model computes
    model_done.set()
    assert decode_in.wait(SAFETY_S)
    decode_done.set()
    model.join(5), decode.join(5)


def test_a_model_call_waits_for_the_decodes_in_progress_and_goes_before_new_ones():
    gate = CpuGate()
    first_in, first_done = threading.Event(), threading.Event()
    first = _in_thread(gate.decode, first_in, first_done)
    assert first_in.wait(SAFETY_S)
    model_in, model_done = threading.Event(), threading.Event()
    model = _in_thread(gate.model, model_in, model_done)
    # The model call waits at the gate (not a sleep: a busy machine may start its thread late).
    assert _until(lambda: gate._model_waiting == 1 or model_in.is_set())
    assert not model_in.is_set()  # the decode in progress finishes first
    second_in, second_done = threading.Event(), threading.Event()
    second = _in_thread(gate.decode, second_in, second_done)
    assert not second_in.wait(0.2)  # a waiting model call goes before a new decode
    first_done.set()
    assert model_in.wait(SAFETY_S)
    assert not second_in.wait(0.2)
    model_done.set()
    assert second_in.wait(SAFETY_S)
    second_done.set()
    for thread in (first, model, second):
        thread.join(5)


def test_decodes_run_side_by_side_when_no_model_call_is_waiting():
    gate = CpuGate()
    events = [(threading.Event(), threading.Event()) for _ in range(2)]
    threads = [_in_thread(gate.decode, entered, release) for entered, release in events]
    assert all(entered.wait(SAFETY_S) for entered, _ in events)
    for _, release in events:
        release.set()
    for thread in threads:
        thread.join(5)
