#!/usr/bin/env bash
# Produce the shipped CNN weights (tacdex/perception/cnn/weights/{contact,slip}.pt) from a
# dataset the repo generates. One command:  bash benchmarks/train_shipped_cnn.sh
# DATA (default data/cnn_train) is resumed if it exists. Runs on CPU; the two models train
# in parallel, one torch thread each (about 30 min on a 2-core machine).
set -euo pipefail
DATA=${DATA:-data/cnn_train}
OUT=${OUT:-tacdex/perception/cnn/weights}
mkdir -p "$OUT"
tacdex dataset generate --out "$DATA" --episodes 320 --frames 24 --seed 7001 --workers 2 --quiet
python -m tacdex.perception.cnn.cli train contact --data "$DATA" --epochs 20 --patience 4 \
    --seed 0 --out "$OUT/contact.pt" --quiet &
CONTACT=$!
python -m tacdex.perception.cnn.cli train slip --data "$DATA" --epochs 16 --patience 4 \
    --seed 0 --out "$OUT/slip.pt" --quiet &
SLIP=$!
wait $CONTACT
wait $SLIP
ls -l "$OUT"
