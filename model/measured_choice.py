"""runtime auto with precision auto (the service's defaults): what serves is chosen by measurement at start.

The CPU's flags cannot say which runtime is fastest: on a 2-core AVX512-BF16 AMD EPYC, ONNX Runtime's fp32 forward
of 9 images took 34 ms against the 47 ms of torch's bf16, which the flags picked (issue 47); on an AVX2 one the flags'
ONNX Runtime won, and another CPU, ORT build or torch release can reverse either. So every candidate that can serve
here is built, checked against torch fp32's answers on a fixed probe, and timed on the set sizes the batcher serves,
all calls alternating (model/runtime_choice.py), and the fastest that passes the check serves. The verdict is kept
beside the graph cache (model/choice_cache.py): a restart on the same CPU and checkpoint measures nothing.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import torch
import torch.nn.functional as F

from model.fast_path import resolve_precision
from model.geometry import geodesic_distance
from model.inference import MAX_IMAGES, PosePredictor, onnx_exportable
from model.preprocess import centre_square_box, crop_parameters
from model.runtime_choice import faster_runtime

if TYPE_CHECKING:
    from model.choice_cache import VerdictCache

log = logging.getLogger(__name__)

# The accuracy check. A candidate's answer to a probe photo (its top hypothesis's rotation, under the predictor's
# ranking) agrees with torch fp32's when it is within AGREEMENT_DEG, Acc@15's own tolerance. A candidate passes when
# at least MIN_AGREEMENT of the probe's answers agree: the issue's bound, whatever serves within 0.5 points of fp32's
# Acc@15. An answer moved beyond 15 degrees changes Acc@15 by at most that one photo, so a candidate that moves at
# most 0.5 % of the answers cannot cost more than 0.5 points on photos like the probe's; with its 64 answers, that
# is none. fp32 runtimes compute the same function up to rounding (tests/test_onnx_runtime.py: 1e-4) and pass. On
# the shipped model (AVX512-BF16 EPYC, 2026-12-25) ONNX Runtime agreed on 64 of 64 and torch bf16 on 60 ("bf16-all"
# on 59), so bf16 fails here, as the issue measured it missing the bound on real crops (0.95 points of Acc@5).
# The probe is synthetic (no photo ships with the service): the check refuses a candidate that moves answers; what
# the served one costs on real photos is `aden evaluate --precision`'s to measure.
AGREEMENT_DEG = 15.0
MIN_AGREEMENT = 0.995
PROBE_SETS, PROBE_IMAGES = 8, MAX_IMAGES - 1  # 8 sets of 9: 64 answers (the first photo of a set answers nothing)
# The batcher's sizes: a set of 9 (the case) and a set of 3. Five rounds (after a warm-up call each): a
# median that two slow calls do not move, for 12 forwards a candidate.
TIMED_SET_SIZES = (MAX_IMAGES - 1, 3)
ROUNDS = 5

ChoiceBy = Literal["measurement", "cache", "flags", "only_candidate"]


@dataclass(frozen=True)
class Candidate:
    runtime: str  # "torch" or "onnxruntime" (model/inference.py)
    precision: str  # "fp32" or "bf16" (model/fast_path.py), or "int8" (onnxruntime: model/onnx_int8.py)

    @property
    def name(self) -> str:
        return f"{self.runtime} {self.precision}"


REFERENCE = Candidate("torch", "fp32")  # what the others are checked against; it always passes


@dataclass(frozen=True)
class Measurement:
    candidate: Candidate
    median_ms: dict[int, float]  # per timed set size: the median of its alternated calls
    agreement: float  # the share of the probe's answers within AGREEMENT_DEG of torch fp32's

    @property
    def accurate(self) -> bool:
        return self.agreement >= MIN_AGREEMENT

    @property
    def total_ms(self) -> float:
        """One set of each timed size: what the choice minimises."""
        return sum(self.median_ms.values())


@dataclass(frozen=True)
class Verdict:
    """What serves, how that was decided, and (measured or cached) every candidate's figures."""

    chosen: Candidate
    by: ChoiceBy
    measurements: tuple[Measurement, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """GET /v1/model's runtime_choice, and the cache's record (model/choice_cache.py)."""
        return {
            "by": self.by,
            "chosen": {"runtime": self.chosen.runtime, "precision": self.chosen.precision},
            "accuracy_check": {
                "within_deg": AGREEMENT_DEG,
                "min_agreement": MIN_AGREEMENT,
                "probe_answers": PROBE_SETS * (PROBE_IMAGES - 1),
            },
            "measured": [
                {
                    "runtime": m.candidate.runtime,
                    "precision": m.candidate.precision,
                    "median_ms": {str(size): round(ms, 3) for size, ms in m.median_ms.items()},
                    "agreement": round(m.agreement, 4),
                    "accurate": m.accurate,
                    "chosen": m.candidate == self.chosen,
                }
                for m in self.measurements
            ],
        }

    @classmethod
    def from_dict(cls, record: Mapping[str, Any], by: ChoiceBy) -> Verdict:
        """The inverse of to_dict; KeyError, TypeError or ValueError for a record that is not one."""
        chosen = Candidate(str(record["chosen"]["runtime"]), str(record["chosen"]["precision"]))
        measurements = tuple(
            Measurement(
                Candidate(str(row["runtime"]), str(row["precision"])),
                {int(size): float(ms) for size, ms in row["median_ms"].items()},
                float(row["agreement"]),
            )
            for row in record["measured"]
        )
        if chosen not in {m.candidate for m in measurements}:
            raise ValueError(f"its choice {chosen.name} is not among its measurements")
        return cls(chosen, by, measurements)

    def summary(self) -> str:
        """One line for the start log: the choice, then each candidate's figures."""
        figures = "; ".join(
            f"{m.candidate.name} "
            + " + ".join(f"{ms:.1f} ms ({size} images)" for size, ms in m.median_ms.items())
            + f", agreement {m.agreement:.2f}{'' if m.accurate else ' (fails the check)'}"
            for m in self.measurements
        )
        return f"serving {self.chosen.name} (by {self.by}){': ' + figures if figures else ''}"


def chooses_by_measurement(runtime: str, precision: str, compile: bool) -> bool:
    """Only the defaults measure: an explicit runtime or precision wins, and --compile is torch's alone (timing
    compiled candidates would compile each, a minute apiece on 2 cores)."""
    return runtime == "auto" and precision == "auto" and not compile


def serving_candidates(device: str | torch.device, backbone: str, int8_accepted: bool = False) -> list[Candidate]:
    """What can serve here, torch fp32 first: torch bf16 where native (emulated bf16 is slower than fp32), ONNX
    Runtime's fp32 on the CPU where it is installed and the backbone exports, and ONNX Runtime's int8 backbone
    there too where `int8_accepted`: its graph is cached and its accuracy record, measured offline on data v2 val
    (model/onnx_int8.py int8_accepted), passed; the synthetic probe cannot judge accuracy on real crops."""
    device = torch.device(device)
    found = [REFERENCE]
    if resolve_precision("auto", device) == "bf16":
        found.append(Candidate("torch", "bf16"))
    if device.type == "cpu" and onnx_exportable(backbone):
        found.append(Candidate("onnxruntime", "fp32"))
        if int8_accepted:
            found.append(Candidate("onnxruntime", "int8"))
    return found


def probe_sets(image_size: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The accuracy check's fixed input: sets of smooth random colour fields (uint8 crops, as the service sends),
    each at the centred square of a 640 x 480 photo. Always the same numbers (seeded), so every start checks alike."""
    generator = torch.Generator().manual_seed(47)
    coarse = torch.rand(PROBE_SETS * PROBE_IMAGES, 3, 8, 8, generator=generator)
    smooth = F.interpolate(coarse, size=(image_size, image_size), mode="bicubic", align_corners=False)
    pixels = (smooth.clamp(0, 1) * 255).round().to(torch.uint8)
    params = crop_parameters(centre_square_box(640, 480), 640, 480).expand(PROBE_IMAGES, 3).clone()
    return [(crops, params) for crops in pixels.split(PROBE_IMAGES)]


def served_answers(predictor: PosePredictor, probe: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """(answers, 3, 3): the top rotation of every photo after each set's first, as the predictor serves it."""
    ranked = predictor.predict_prepared(probe, top_k=1)
    return torch.stack([image.best_rotation for images in ranked for image in images[1:]])


def agreement(answers: torch.Tensor, reference: torch.Tensor) -> float:
    """The share of `answers` within AGREEMENT_DEG of `reference`'s."""
    degrees = torch.rad2deg(geodesic_distance(answers.double(), reference.double()))
    return float((degrees <= AGREEMENT_DEG).double().mean())


def timed_call(predictor: PosePredictor, views: int) -> Callable[[], object]:
    """One set of `views` images through the predictor's forward (on a GPU, waited for: its calls return early)."""
    size = predictor.config.image_size
    images = torch.randn(1, views, 3, size, size, generator=torch.Generator().manual_seed(views))
    params = torch.tensor([0.0, 0.0, 2.0]).expand(1, views, 3)
    mask = torch.ones(1, views, dtype=torch.bool)

    def call() -> object:
        outputs = predictor.forward(images, params, mask)
        if predictor.device.type == "cuda":
            torch.cuda.synchronize(predictor.device)
        return outputs

    return call


Build = Callable[[Candidate], PosePredictor]
Calls = Mapping[tuple[Candidate, int], Callable[[], object]]
Measure = Callable[[Calls], tuple[object, dict[tuple[Candidate, int], float]]]


def measure_candidates(predictors: Mapping[Candidate, PosePredictor], measure: Measure) -> list[Measurement]:
    """Each candidate checked on the probe against the reference (the first), then all timed together. A candidate
    that fails to run is left out, logged; the reference's failure is raised."""
    (reference_candidate, reference), *others = predictors.items()
    probe = probe_sets(reference.config.image_size)
    with torch.inference_mode():
        reference_answers = served_answers(reference, probe)
        agreements = {reference_candidate: 1.0}
        for candidate, predictor in others:
            try:
                agreements[candidate] = agreement(served_answers(predictor, probe), reference_answers)
                for views in TIMED_SET_SIZES:  # every timed call once, so none fails inside the timing
                    timed_call(predictor, views)()
            except Exception as error:
                agreements.pop(candidate, None)
                log.warning("runtime auto: %s fails to run (%s): not a candidate", candidate.name, error)
        calls = {(c, views): timed_call(predictors[c], views) for views in TIMED_SET_SIZES for c in agreements}
        _, medians = measure(calls)
    return [
        Measurement(candidate, {views: medians[(candidate, views)] for views in TIMED_SET_SIZES}, share)
        for candidate, share in agreements.items()
    ]


def fastest_accurate(measurements: Sequence[Measurement]) -> Candidate:
    """The fastest candidate that passes the check; ties go to the first listed (torch fp32 is first, and passes)."""
    return min((m for m in measurements if m.accurate), key=lambda m: m.total_ms).candidate


def _built(build: Build, candidates: Sequence[Candidate]) -> dict[Candidate, PosePredictor]:
    predictors = {}
    for candidate in candidates:
        try:
            predictors[candidate] = build(candidate)
        except Exception as error:
            if candidate == REFERENCE:
                raise
            log.warning("runtime auto: %s cannot be built (%s): not a candidate", candidate.name, error)
    return predictors


def choose_served(
    build: Build,
    candidates: Sequence[Candidate],
    cache: VerdictCache | None = None,
    measure: Measure | None = None,
) -> tuple[PosePredictor, Verdict]:
    """The predictor to serve and why. `build` makes a candidate's predictor; `candidates` start with torch fp32
    (serving_candidates); `cache` holds an earlier verdict for this CPU and checkpoint; `measure` times the calls
    (default faster_runtime, alternating, ROUNDS rounds; tests inject their own figures)."""
    if candidates[0] != REFERENCE:
        raise ValueError(f"the candidates must start with {REFERENCE.name}, the accuracy check's reference")
    if len(candidates) == 1:
        return build(REFERENCE), Verdict(REFERENCE, "only_candidate")
    cached = None if cache is None else cache.read(candidates)
    if cached is not None:
        try:
            return build(cached.chosen), cached
        except Exception as error:
            if cached.chosen == REFERENCE:
                raise
            log.warning("runtime auto: the cached choice %s cannot be built (%s): measuring", cached.chosen.name, error)
    predictors = _built(build, candidates)
    measurements = measure_candidates(predictors, measure or (lambda calls: faster_runtime(calls, rounds=ROUNDS)))
    verdict = Verdict(fastest_accurate(measurements), "measurement", tuple(measurements))
    if cache is not None:
        cache.write(verdict)
    return predictors[verdict.chosen], verdict
