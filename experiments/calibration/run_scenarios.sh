#!/usr/bin/env bash
# Run every thesis scenario (torchbundle/conf/experiment/thesis/*.yaml) through the CLI,
# one after another (the machine's cores are shared), into outputs/thesis/<name>,
# and copy each run's figure (bundle.png, written by the CLI itself) to docs/<name>.png.
# No time limit: each run ends at gtol (certified, solver=auto) or says why not in its last line.
# Usage: experiments/calibration/run_scenarios.sh [name ...]
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
names=("$@")
if [ ${#names[@]} -eq 0 ]; then
  for f in torchbundle/conf/experiment/thesis/*.yaml; do names+=("$(basename "$f" .yaml)"); done
fi
mkdir -p outputs/thesis
for name in "${names[@]}"; do
  echo "== $name"
  start=$SECONDS
  if python -m torchbundle "experiment=thesis/$name" "hydra.run.dir=outputs/thesis/$name" resume=false \
      > "outputs/thesis/$name.log" 2>&1; then
    cp "outputs/thesis/$name/bundle.png" "docs/$name.png"
    echo "$((SECONDS - start)) s; $(tail -1 "outputs/thesis/$name.log" | cut -c1-300)"
  else
    echo "failed, see outputs/thesis/$name.log"
  fi
done
