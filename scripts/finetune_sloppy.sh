#!/usr/bin/env bash
# Issue 43, item 3: the shipped model fine-tuned on crops around sloppy boxes (`aden train --crop-jitter sloppy`:
# sides up to 20 % off, the centre up to 10 %, as `aden evaluate --boxes jitter` draws them), so that the box finder's
# error costs little. `make finetune-sloppy` runs it; it resumes where it stopped (RUN/state.pt).
#
# One jittered crop a frame in the stem cache (built once, ~40 min on 2 cores), then CHUNKS chunks of CHUNK_MINUTES
# of training on a cosine rate over STEPS; after each chunk its checkpoint is kept as RUN/step-<N>.safetensors and
# scored on the val sample of held-out objects, photos only (RUN/val-<N>.json): the checkpoint is chosen there
# (scripts/finetune_sloppy_report.py), never on a test split. The shipped model itself is scored first (step 0).
set -euo pipefail
BIN=${BIN:-.venv/bin}
DATA=${DATA:-data/render-v2}
RUN=${RUN:-runs/finetune-sloppy}
INIT=${INIT:-model/weights/aden_cpu.safetensors}
CHUNKS=${CHUNKS:-4}
CHUNK_MINUTES=${CHUNK_MINUTES:-25}
STEPS=${STEPS:-1500}
LR=${LR:-5e-5}
VAL_SEQUENCES=${VAL_SEQUENCES:-4}

MODEL='{"feature_norm": true, "reference_concat": true, "pooling": "spatial"}'
LOSS='{"include_reference_image": false, "smooth_below_deg": 5.0, "smooth_below_translation": 0.05, "num_negatives": 256, "negatives": "noisy+clean", "negative_exclusion_deg": 10.0}'
mkdir -p "$RUN"

score() {  # checkpoint, step: photos-only well-posed accuracy on the val sample, ranked as the service ranks
    test -f "$RUN/val-$2.json" || "$BIN/aden" evaluate --boxes none --data "$DATA" --split val \
        --max-sequences "$VAL_SEQUENCES" --orders 2 --checkpoint "$1" --ranking mm --candidates 50 \
        --out "$RUN/val-$2.json"
}

score "$INIT" 0
for _ in $(seq 1 "$CHUNKS"); do
    resume=()
    test -f "$RUN/state.pt" && resume=(--resume)
    "$BIN/aden" train --data "$DATA" --out "$RUN" --preset cpu --stem-blocks 14 --variants 1 --crop-jitter sloppy \
        --cache "$RUN/stem_cache_14x1_sloppy.safetensors" --n-range 2 8 --bf16 auto --checkpoint-every 250 \
        --workers 2 --steps "$STEPS" --lr-schedule cosine --model "$MODEL" --loss "$LOSS" --batch-size 16 \
        --lr "$LR" --warmup-steps 50 --init "$INIT" --max-minutes "$CHUNK_MINUTES" "${resume[@]}"
    step=$("$BIN/python" -c "from model.checkpoint import read_metadata; import sys; \
print(read_metadata(sys.argv[1])['train_steps'])" "$RUN/checkpoint.safetensors")
    cp "$RUN/checkpoint.safetensors" "$RUN/step-$step.safetensors"
    score "$RUN/step-$step.safetensors" "$step"
    test "$step" -ge "$STEPS" && break
done
