#!/usr/bin/env bash
# One task's offline pipeline, end to end, on this machine and without Ray: the zoo's
# stages for one task (`bagdyn zoo --engine local`): simulate it with the MuJoCo bag
# world, convert the task files to MCAP bags, train APM and PPM at h=1 and h=5, export a
# TorchScript bundle and evaluate it (report.md, CSV, PNG). What is done is skipped, so
# running it again continues; the folder is $ZOO/task$TASK, the one `bagdyn zoo --out $ZOO`
# works in, so either continues the other's work.
#
#   TASK=1 bash scripts/make_bundle.sh                          # runs/task1/{data,bags,runs,bundle,report}
#   TASK=3 ZOO=runs/mine bash scripts/make_bundle.sh --counts 800 100 100 --ppm-epochs 1000 \
#     --batches 0 --device cuda                                 # the paper's scale, on a GPU
#
# Further arguments are `bagdyn zoo`'s (bagdyn zoo --help); its defaults (ZooConfig and
# training/configs/*.json) are the committed bundles' budget on this 2-core machine.
set -euo pipefail
# The whole job is one function, read before it runs: bash reads a script as it goes, so editing
# this file under a running job would otherwise make it run garbage.
main() {
  ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
  bash "$ROOT/scripts/setup.sh"
  # shellcheck disable=SC1091
  source "$ROOT/scripts/env.sh"
  cd "$ROOT"
  TASK="${TASK:-1}"
  ZOO="${ZOO:-runs}"
  bagdyn zoo --tasks "$TASK" --out "$ZOO" --engine local "$@"
  cat "$ZOO/task$TASK/report/report.md"
}
main "$@"
exit
