#!/usr/bin/env bash
# Produce the shipped CNN weights (tacdex/perception/cnn/weights/{contact,slip}.pt, the
# contact model's shape row and the temporal slip head slip_temporal.npz) from a
# dataset the repo generates. One command:  bash benchmarks/train_shipped_cnn.sh
# DATA (default data/cnn_train, about 13 GB) is resumed if it exists. Runs on CPU and is
# deterministic (fixed seeds, one torch thread per process). The contact model trains on
# the dataset's first 384 episodes (the same episodes as a 384-episode dataset of this
# seed), the slip model on all 768 in two data-parallel processes (torchrun, gloo) beside
# it; then the contact model's shape row and the temporal head. About 38 min on the 2-core
# machine, estimated from its parts (nineteenth session: dataset 2.5 min, slip 17 min
# alone, head 5 min; contact about 15 min alone, earlier sessions; shape row about 3 min,
# twenty-third session).
set -euo pipefail
DATA=${DATA:-data/cnn_train}
OUT=${OUT:-tacdex/perception/cnn/weights}
mkdir -p "$OUT"
export OMP_NUM_THREADS=1
tacdex dataset generate --out "$DATA" --episodes 768 --frames 32 --seed 7001 --workers 2 --quiet
python -m tacdex.perception.cnn.cli train contact --data "$DATA" --max-episodes 384 \
    --epochs 16 --patience 4 --frames-per-episode 12 --seed 0 --out "$OUT/contact.pt" --quiet &
CONTACT=$!
# slip: 8 clips from each of 8 episodes a step (not all 32 of each), every quarter turn
# alike; 32 epochs see as many clips as 16 of whole episodes
torchrun --standalone --nproc_per_node 2 -m tacdex.perception.cnn.cli train slip \
    --data "$DATA" --epochs 32 --patience 8 --frames-per-episode 8 --batch-episodes 8 \
    --turn-prob 0.75 --seed 0 --out "$OUT/slip.pt" --quiet
wait $CONTACT
# the contact model's point-versus-patch row, fitted on its frozen features (about 3 min)
python -m tacdex.perception.cnn.shape_fit --contact "$OUT/contact.pt" --out "$OUT/contact.pt"
# the temporal slip head reads the new CNNs' outputs (about 5 min more)
python -m tacdex.perception.cnn.slip_temporal_fit --contact "$OUT/contact.pt" --slip "$OUT/slip.pt" \
    --out "$OUT/slip_temporal.npz"
ls -l "$OUT"
