"""The fast path: precision choice, cgroup quota, exact factored heads, bf16 where it keeps the ranking, NODELAY,
low-priority decode threads."""

from __future__ import annotations

import os
import socket
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest
import torch

from model import hardware
from model.aden import ADen
from model.config import tiny
from model.fast_path import resolve_precision
from model.inference import PosePredictor
from service.server import _bind


def test_precision_auto_follows_the_hardware(monkeypatch):
    monkeypatch.setattr("model.fast_path.bf16_supported", lambda: True)
    assert resolve_precision("auto", "cpu") == "bf16"
    monkeypatch.setattr("model.fast_path.bf16_supported", lambda: False)
    assert resolve_precision("auto", "cpu") == "fp32"
    assert resolve_precision("bf16", "cpu") == "bf16"
    with pytest.raises(ValueError, match="choose one of"):
        resolve_precision("fp16")


@pytest.mark.parametrize(
    ("files", "quota"),
    [
        ({"cpu.max": "max 100000\n"}, None),
        ({"cpu.max": "150000 100000\n"}, 1.5),
        ({"cpu/cpu.cfs_quota_us": "200000\n", "cpu/cpu.cfs_period_us": "100000\n"}, 2.0),
        ({"cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n"}, None),
        ({}, None),
    ],
)
def test_cgroup_quota_v2_and_v1(tmp_path, files, quota):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert hardware.cgroup_cpu_quota(tmp_path) == quota
    cores = hardware.available_cpus(tmp_path)
    assert 1 <= cores <= len(hardware.os.sched_getaffinity(0))
    if quota is not None:
        assert cores == min(len(hardware.os.sched_getaffinity(0)), max(1, int(quota)))


def test_factored_heads_equal_the_plain_heads():
    model = ADen(tiny().model).eval()
    features = torch.randn(2, 4, model.config.d_model)
    plain = model.heads(features)  # autograd on: the training form
    with torch.inference_mode():
        fast = model.heads(features)
    for key in ("pred_quaternions", "pred_translations", "pred_logits"):
        torch.testing.assert_close(fast[key], plain[key], atol=1e-5, rtol=1e-5)


def test_channels_last_and_bf16_predictors():
    model = ADen(tiny().model).eval()
    size = model.config.image_size
    images, params = torch.randn(1, 3, 3, size, size), torch.tensor([[[0.0, 0.0, 2.0]] * 3])
    with torch.inference_mode():
        reference = PosePredictor(model).forward(images, params)
        nhwc = PosePredictor(ADen(tiny().model).eval(), channels_last=True)
        nhwc.model.load_state_dict(model.state_dict())
        fast = nhwc.forward(images, params)
        torch.testing.assert_close(fast["pred_logits"], reference["pred_logits"], atol=1e-4, rtol=1e-4)
        mixed = PosePredictor(model, precision="bf16", channels_last=True).forward(images, params)
    # bf16 in the backbone and fusion only: the heads' outputs are fp32 and close to fp32's.
    assert mixed["pred_logits"].dtype == torch.float32
    assert torch.isfinite(mixed["pred_logits"]).all()
    assert (mixed["pred_rotations"] - reference["pred_rotations"]).abs().max() < 0.1


def test_the_rest_listener_gives_accepted_sockets_tcp_nodelay():
    # asyncio sets TCP_NODELAY only on sockets whose proto is IPPROTO_TCP; without it, Nagle and delayed ACKs
    # cost every request of a keep-alive connection about 40 ms.
    sock = _bind("127.0.0.1", 0)
    try:
        assert sock.proto == socket.IPPROTO_TCP
        assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
    finally:
        sock.close()


def test_numpy_normalize_and_stack_equal_the_torch_formulas():
    from PIL import Image

    from model.preprocess import IMAGENET_MEAN, IMAGENET_STD, normalize, normalize_pixels, pixels_chw, stack_crops

    pixels = torch.randint(0, 256, (40, 30, 3), dtype=torch.uint8).numpy()
    image = Image.fromarray(pixels)
    expected = (
        torch.from_numpy(pixels).float().permute(2, 0, 1) / 255.0 - torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    ) / (torch.tensor(IMAGENET_STD).view(3, 1, 1))
    assert torch.equal(normalize(image), expected)
    # The service's path: uint8 crops stacked, then normalised in the model's thread, bit for bit the same.
    assert torch.equal(normalize_pixels(stack_crops([pixels_chw(pixels)] * 2)), torch.stack([expected] * 2))
    crops = [torch.randn(3, 8, 8) for _ in range(4)]
    assert torch.equal(stack_crops(crops), torch.stack(crops))


# ~28 s of torch.compile for an opt-in runtime (ADEN_COMPILE): run by make test-slow, to keep make test under 10 min
@pytest.mark.slow
def test_compiled_predictor_equals_eager_and_keeps_one_graph_across_set_sizes():
    # Dynamic shapes: after the one-set and two-set graphs (the service's warm-up), new sizes compile nothing.
    torch._dynamo.reset()
    model = ADen(tiny().model).eval()
    eager = PosePredictor(model)
    same_weights = ADen(tiny().model).eval()
    same_weights.load_state_dict(model.state_dict())
    compiled = PosePredictor(same_weights, compile=True)
    assert isinstance(compiled.model.backbone, torch._dynamo.eval_frame.OptimizedModule)
    size = model.config.image_size

    def outputs(predictor, sets, views):
        generator = torch.Generator().manual_seed(sets * 10 + views)
        images = torch.randn(sets, views, 3, size, size, generator=generator)
        with torch.inference_mode():
            return predictor.forward(images, torch.tensor([0.0, 0.0, 2.0]).expand(sets, views, 3))

    for sets, views in [(1, 2), (2, 2)]:
        outputs(compiled, sets, views)
    frames_before = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    for sets, views in [(3, 5), (1, 9), (4, 10)]:
        got, want = outputs(compiled, sets, views), outputs(eager, sets, views)
        for key in ("pred_quaternions", "pred_translations", "pred_logits"):
            torch.testing.assert_close(got[key], want[key], atol=1e-4, rtol=1e-4)
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == frames_before


def _nice_of_this_thread() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice values are Linux's")
def test_lower_thread_priority_changes_only_the_calling_thread():
    from model.hardware import lower_thread_priority

    before = _nice_of_this_thread()
    with ThreadPoolExecutor(1, initializer=lower_thread_priority, initargs=(19,)) as pool:
        assert pool.submit(_nice_of_this_thread).result() == 19
    with ThreadPoolExecutor(1, initializer=lower_thread_priority, initargs=(0,)) as pool:
        assert pool.submit(_nice_of_this_thread).result() == before
    assert _nice_of_this_thread() == before


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice values are Linux's")
def test_a_forbidden_priority_change_leaves_the_thread_working(monkeypatch):
    # In a sandbox that refuses setpriority, the decode pool must still run (an initializer that raises
    # would break every decode of the server).
    from model.hardware import lower_thread_priority

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "setpriority", refuse)
    with ThreadPoolExecutor(1, initializer=lower_thread_priority, initargs=(19,)) as pool:
        assert pool.submit(lambda: 2 + 2).result() == 4
    assert lower_thread_priority(19) is False


def test_decode_threads_run_torch_ops_on_one_thread_and_leave_the_others_theirs():
    # From a thread of its own a torch op would start an OpenMP team beside the model's; a decode thread's
    # team is one thread, while the calling thread and threads started later keep torch's setting.
    from service.decode_threads import init_decode_thread

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with ThreadPoolExecutor(1, initializer=init_decode_thread, initargs=(0,)) as pool:
            assert pool.submit(torch.get_num_threads).result() == 1
        with ThreadPoolExecutor(1) as pool:
            assert pool.submit(torch.get_num_threads).result() == 2
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)


def test_a_decode_thread_whose_torch_threads_cannot_be_set_still_decodes(monkeypatch):
    import service.decode_threads as decode_threads

    def refuse(*args, **kwargs):
        raise RuntimeError("no OpenMP library found")

    monkeypatch.setattr(decode_threads, "threadpool_limits", refuse)
    with ThreadPoolExecutor(1, initializer=decode_threads.init_decode_thread, initargs=(0,)) as pool:
        assert pool.submit(lambda: 2 + 2).result() == 4


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice values are Linux's")
def test_the_servers_decode_threads_run_at_the_configured_nice(tmp_path):
    # A real loopback server decodes a request; its decode threads carry ADEN_PREPROCESS_NICE, the rest not,
    # and run torch's ops on one thread.
    import httpx

    from model.checkpoint import save_checkpoint
    from perf.photos import jpeg_views
    from tests.service.conftest import ServerThread, settings_for

    checkpoint = save_checkpoint(tmp_path / "tiny.safetensors", ADen(tiny().model))
    before = _nice_of_this_thread()
    server = ServerThread(settings_for(checkpoint, preprocess_nice=7)).start()
    try:
        files = [("images", (f"{i}.jpg", data, "image/jpeg")) for i, data in enumerate(jpeg_views(3, 64, 48))]
        assert httpx.post(f"{server.url}/v1/poses", files=files, timeout=30).status_code == 200
        assert server.engine._pool.submit(_nice_of_this_thread).result() == 7
        assert server.engine._pool.submit(torch.get_num_threads).result() == 1  # its torch ops stay on it
        assert _nice_of_this_thread() == before
    finally:
        server.stop()
