#!/usr/bin/env bash
# The offline pipeline for one task, end to end: simulate it with the MuJoCo
# bag world, convert the task files to MCAP bags, train APM and PPM at h=1 and
# h=5, export a TorchScript bundle and evaluate it (report.md, CSV, PNG).
# Every step resumes or skips what is done, so running it again continues.
#
#   TASK=1 OUT=runs/task1 COUNTS="64 8 16" PPM_EPOCHS=24 APM_EPOCHS=5 BATCHES=60 bash scripts/make_bundle.sh
#
# The defaults are the budget of the committed bundles on this 2-core machine
# (see models/task*/report/report.md for the wall time); the paper's scale is
# COUNTS="800 100 100" with no epoch or batch cap (EPOCHS=1000 BATCHES=0,
# early stopping decides) and DEVICE=cuda on a GPU. ABLATE=1 first runs the
# PPM h=1 ablation (inputs, noise, sizes) on the same bags into $OUT/ablation
# and then trains the variant it chose (the cheapest within 5% of the best).
set -euo pipefail
# The whole job is one function, read before it runs: bash reads a script as it goes, so editing
# this file under a running job would otherwise make it run garbage (seen here: a job died after
# its training with "ns: command not found").
main() {
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "$ROOT/scripts/env.sh"
cd "$ROOT"

TASK="${TASK:-1}"
OUT="${OUT:-runs/task$TASK}"
read -r -a COUNTS <<< "${COUNTS:-64 8 16}"
# The zoo's budget (ZooConfig): PPMs 24 epochs on a cosine learning-rate
# schedule, each batch 16 windows of 8 rollout steps (training/configs/
# default.json), APMs 5 (their validation accuracy stopped improving after
# 3); EPOCHS sets both.
PPM_EPOCHS="${EPOCHS:-${PPM_EPOCHS:-24}}"
APM_EPOCHS="${EPOCHS:-${APM_EPOCHS:-5}}"
BATCHES="${BATCHES:-60}"
DEVICE="${DEVICE:-cpu}"
SEED="${SEED:-0}"
WORKERS="${WORKERS:-$(nproc)}"
# The default models: PPM_CONFIG (training/configs/default.json: motion
# history, mesh space, the linear prior, 8-step rollout training; the recipe
# the ablation of models/recipe_ablation chose) and APM_CONFIG
# (training/configs/apm.json, the same sizes, labels on the task's motion
# scale): normalized inputs and targets, half the paper's latent sizes, 2
# processing steps, Adam at 1e-3; all recorded in the bundle. paper_size.json and
# apm_paper_size.json are the same at the paper's sizes (5 steps);
# CONFIG=/dev/null (for both) gives the paper's reference settings.
PPM_CONFIG="${CONFIG:-${PPM_CONFIG:-$ROOT/training/configs/default.json}}"
APM_CONFIG="${CONFIG:-${APM_CONFIG:-$ROOT/training/configs/apm.json}}"

bagdyn simulate --tasks "$TASK" --splits train valid test --counts "${COUNTS[@]}" --seed "$SEED" \
  --out "$OUT/data" --workers "$WORKERS"
bagdyn convert "$OUT/data" --out "$OUT/bags"
stem="$(basename "$(ls "$OUT"/data/s"${TASK}"_*_train.h5)" _train.h5)"
bags="$OUT/bags/$stem"

if [[ "${ABLATE:-0}" == 1 ]]; then
  bagdyn ablate --train "${bags}_train" --valid "${bags}_valid" --test "${bags}_test" --out "$OUT/ablation" \
    --config "$ROOT/training/configs/ablation_base.json" --max-epochs "${ABLATE_EPOCHS:-6}" --max-batches-per-epoch "${ABLATE_BATCHES:-50}" \
    --seed "$SEED" --workers 2
  PPM_CONFIG="$OUT/ablation/chosen_config.json"
fi

train() {  # module horizon config epochs
  bagdyn train --train "${bags}_train" --valid "${bags}_valid" --module "$1" --horizon "$2" \
    --run "$OUT/runs/$1_h$2" --config "$3" --max-epochs "$4" --max-batches-per-epoch "$BATCHES" \
    --device "$DEVICE" --seed "$SEED" --threads 1 --quiet
}
for horizon in 1 5; do  # two runs at a time, one thread each: both cores busy
  train apm "$horizon" "$APM_CONFIG" "$APM_EPOCHS" & apm=$!
  train ppm "$horizon" "$PPM_CONFIG" "$PPM_EPOCHS" & ppm=$!
  wait "$apm"
  wait "$ppm"
done
[[ -d "$OUT/bundle" ]] || bagdyn export --runs "$OUT/runs" --out "$OUT/bundle"
bagdyn evaluate --bundle "$OUT/bundle" --split "train=${bags}_train" --split "valid=${bags}_valid" \
  --split "test=${bags}_test" --out "$OUT/report"
cat "$OUT/report/report.md"
}
main "$@"
exit
