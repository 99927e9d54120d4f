"""Training: the cached-stem recipe equals end-to-end encoding, batches are right, and the loop saves and resumes."""

import socket

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from model.aden import ADen
from model.checkpoint import load_checkpoint, read_metadata
from model.config import LossConfig, cpu, tiny
from model.criterion import ADenCriterion
from model.data.co3d import CO3DDataset
from model.training.feature_cache import StemCache, build_stem_cache
from model.training.loop import TrainConfig, learning_rate, train
from model.training.sources import CachedStemSource, SetSizeBatchSampler
from tests.data.co3d_fixture import write_fixture
from tests.toy_task import make_sets

STEM_BLOCKS = 14


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_fixture(tmp_path_factory.mktemp("co3d"))


@pytest.fixture(scope="module")
def model_and_cache(root, tmp_path_factory):
    model = ADen(cpu().model.replace(pretrained_backbone=False, image_size=64))
    dataset = CO3DDataset(root, split="train", image_size=64, num_images=(2, 4))
    cache = build_stem_cache(dataset, model, STEM_BLOCKS, num_variants=2, seed=0, workers=0)
    path = tmp_path_factory.mktemp("cache") / "stems.safetensors"
    cache.save(path)
    return model, dataset, StemCache.load(path)


@pytest.mark.parametrize("sequence", [0, -1])  # the first and the last sequence filled into the cache
def test_cached_stems_encode_like_the_full_network_on_the_evaluation_crop(model_and_cache, sequence):
    model, dataset, cache = model_and_cache
    dataset.jitter = False
    sequence = sequence % len(dataset.sequences)
    item = dataset.get_set(sequence, [0, 1, 2, 3])
    lo, hi = cache.sequence_ranges[sequence]
    assert hi - lo == 4
    assert hi <= cache.maps.shape[1]
    mask = torch.ones(1, 4, dtype=torch.bool)
    model.eval()
    with torch.no_grad():
        full = model.encode(item["images"][None], item["crop_params"][None], mask)
        cached = model.encode(cache.maps[0, lo:hi].float()[None], cache.crop_params[0, lo:hi][None], mask, STEM_BLOCKS)
    assert torch.allclose(cache.crop_params[0, lo:hi], item["crop_params"])
    assert torch.allclose(full, cached, atol=2e-2), (full - cached).abs().max()


def test_jittered_variants_differ_from_the_evaluation_crop(model_and_cache):
    _, _, cache = model_and_cache
    assert cache.num_variants == 2
    assert not torch.allclose(cache.crop_params[0], cache.crop_params[1])


def test_jitter_all_jitters_the_first_variant_too(root, model_and_cache):
    model, _, cache = model_and_cache
    dataset = CO3DDataset(root, split="train", image_size=64, num_images=(2, 4), crop_jitter="sloppy")
    sloppy = build_stem_cache(dataset, model, STEM_BLOCKS, num_variants=1, seed=0, workers=0, jitter_all=True)
    assert sloppy.num_variants == 1
    assert not torch.allclose(sloppy.crop_params[0], cache.crop_params[0])  # cache's variant 0: the eval crop


def test_cached_batches_have_one_n_and_cameras_normalised_like_the_loader(model_and_cache):
    _, dataset, cache = model_and_cache
    source = CachedStemSource(cache, batch_size=1, n_range=(2, 4), seed=0)
    for _ in range(5):
        batch = next(iter(source))
        n = batch["images"].shape[1]
        assert 2 <= n <= 4
        assert batch["mask"].all()
        assert batch["images"].shape[2:] == cache.maps.shape[2:]
        assert torch.allclose(batch["rotations"][0, 0], torch.eye(3), atol=1e-5)
        assert batch["translations"][0, 0].norm().item() == pytest.approx(1.0, abs=1e-5)
    # The same frames through the loader give the same normalised cameras (replaying the source's draws).
    source.rng, replay = np.random.default_rng(5), np.random.default_rng(5)
    replay.choice(source.eligible, size=1, replace=False)
    frames = replay.choice(4, size=3, replace=False).tolist()
    batch = source.sample(3)
    reference = dataset.get_set(0, frames)
    assert torch.allclose(batch["rotations"][0], reference["rotations"], atol=1e-5)
    assert torch.allclose(batch["translations"][0], reference["translations"], atol=1e-5)


def test_cached_batches_larger_than_the_split_repeat_sequences(model_and_cache):
    _, _, cache = model_and_cache
    source = CachedStemSource(cache, batch_size=3 * len(cache.sequence_ranges), n_range=(2, 2), seed=0)
    batch = source.sample(2)
    assert batch["images"].shape[0] == 3 * len(cache.sequence_ranges)


def test_batch_sampler_draws_one_n_per_batch():
    batches = list(SetSizeBatchSampler(40, 4, (2, 10), seed=1))
    assert len(batches) == 10
    sizes = {n for batch in batches for _, n in batch}
    assert len(sizes) > 2
    assert all(2 <= n <= 10 for n in sizes)
    assert all(len({n for _, n in batch}) == 1 for batch in batches)


def toy_batches(seed=0, batch=4):
    generator = torch.Generator().manual_seed(seed)
    while True:
        yield make_sets(batch, 2, generator, fixed_reference=True)


def test_loop_trains_saves_a_checkpoint_and_resumes(tmp_path):
    torch.manual_seed(0)
    model = ADen(tiny().model)
    config = TrainConfig(steps=4, lr=1e-3, checkpoint_every=2, log_every=1)
    train(model, ADenCriterion(LossConfig()), toy_batches(), config, tmp_path, metadata={"recipe": "toy"})
    assert read_metadata(tmp_path / "checkpoint.safetensors")["train_steps"] == "4"
    first = load_checkpoint(tmp_path / "checkpoint.safetensors")
    assert torch.equal(first.generator.queries.weight, model.generator.queries.weight)
    resumed = ADen(tiny().model)
    train(resumed, ADenCriterion(LossConfig()), toy_batches(1), TrainConfig(steps=6, lr=1e-3), tmp_path, resume=True)
    assert read_metadata(tmp_path / "checkpoint.safetensors")["train_steps"] == "6"
    assert (tmp_path / "tensorboard").is_dir()
    assert not torch.equal(resumed.generator.queries.weight, model.generator.queries.weight)


def test_a_time_budget_stops_the_run_and_saves_where_it_stopped(tmp_path):
    torch.manual_seed(0)
    model = ADen(tiny().model)
    config = TrainConfig(steps=100_000, lr=1e-3, checkpoint_every=100_000, max_seconds=1.0)
    train(model, ADenCriterion(LossConfig()), toy_batches(), config, tmp_path)
    steps = int(read_metadata(tmp_path / "checkpoint.safetensors")["train_steps"])
    assert 1 <= steps < 100_000  # stopped by the budget, not the schedule, and saved (not a checkpoint_every)
    assert torch.equal(
        load_checkpoint(tmp_path / "checkpoint.safetensors").generator.queries.weight, model.generator.queries.weight
    )


def test_cosine_schedule_warms_up_and_decays_to_a_tenth():
    config = TrainConfig(steps=100, lr=1.0, lr_schedule="cosine", warmup_steps=10)
    assert learning_rate(config, 0) == pytest.approx(0.1)
    assert learning_rate(config, 10) == pytest.approx(1.0)
    assert learning_rate(config, 100) == pytest.approx(0.1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, port: int, out: str) -> None:
    import os

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE="2")
    torch.set_num_threads(1)
    torch.distributed.init_process_group("gloo", rank=rank, world_size=2)
    torch.manual_seed(0)  # same initial weights, as `aden train` seeds every rank alike
    model = ADen(tiny().model)
    train(model, ADenCriterion(LossConfig()), toy_batches(seed=rank), TrainConfig(steps=3, lr=1e-3), f"{out}/{rank}")
    torch.save(model.state_dict(), f"{out}/weights_{rank}.pt")
    torch.distributed.destroy_process_group()


def test_two_process_ddp_keeps_replicas_identical(tmp_path):
    context = mp.get_context("spawn")
    port = _free_port()
    processes = [context.Process(target=_ddp_worker, args=(r, port, str(tmp_path))) for r in range(2)]
    for p in processes:
        p.start()
    for p in processes:
        p.join(timeout=180)
        assert p.exitcode == 0
    states = [torch.load(tmp_path / f"weights_{r}.pt") for r in range(2)]
    for key, value in states[0].items():
        assert torch.equal(value, states[1][key]), key
    # The ranks saw different data yet hold the same weights, and those weights moved.
    torch.manual_seed(0)
    start = ADen(tiny().model).state_dict()
    assert not torch.equal(start["generator.queries.weight"], states[0]["generator.queries.weight"])


def test_a_state_without_optimizer_moments_resumes_at_its_step_with_its_weights(tmp_path):
    # What scripts/learn_e2e.py writes from a committed checkpoint on a fresh machine: weights and step, no Adam.
    torch.manual_seed(0)
    model = ADen(tiny().model)
    torch.save({"model": model.state_dict(), "step": 3}, tmp_path / "state.pt")
    resumed = ADen(tiny().model)
    train(resumed, ADenCriterion(LossConfig()), toy_batches(1), TrainConfig(steps=5, lr=0.0), tmp_path, resume=True)
    assert read_metadata(tmp_path / "checkpoint.safetensors")["train_steps"] == "5"
    assert torch.equal(resumed.generator.queries.weight, model.generator.queries.weight)  # lr 0: the state's weights
