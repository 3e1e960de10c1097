#!/usr/bin/env bash
# Produce the shipped CNN weights (tacdex/perception/cnn/weights/{contact,slip}.pt and the
# temporal slip head slip_temporal.npz) from a
# dataset the repo generates. One command:  bash benchmarks/train_shipped_cnn.sh
# DATA (default data/cnn_train) is resumed if it exists. Runs on CPU and is deterministic
# (fixed seeds, one torch thread per model); the two models train in parallel, about
# 17 min on the 2-core machine (dataset ~1-2 min, contact and slip side by side, the head).
set -euo pipefail
DATA=${DATA:-data/cnn_train}
OUT=${OUT:-tacdex/perception/cnn/weights}
mkdir -p "$OUT"
export OMP_NUM_THREADS=1
tacdex dataset generate --out "$DATA" --episodes 384 --frames 32 --seed 7001 --workers 2 --quiet
python -m tacdex.perception.cnn.cli train contact --data "$DATA" --epochs 16 --patience 4 \
    --frames-per-episode 12 --seed 0 --out "$OUT/contact.pt" --quiet &
CONTACT=$!
python -m tacdex.perception.cnn.cli train slip --data "$DATA" --epochs 16 --patience 3 \
    --frames-per-episode 32 --seed 0 --out "$OUT/slip.pt" --quiet &
SLIP=$!
wait $CONTACT
wait $SLIP
# the temporal slip head reads the new CNNs' outputs (about 5 min more)
python -m tacdex.perception.cnn.slip_temporal_fit --contact "$OUT/contact.pt" --slip "$OUT/slip.pt" \
    --out "$OUT/slip_temporal.npz"
ls -l "$OUT"
