#!/usr/bin/env bash
# Run every thesis scenario (torchbundle/conf/experiment/thesis/*.yaml) through the CLI,
# one after another (the machine's cores are shared), into outputs/thesis/<name>,
# then compose one small PNG a scenario into docs/ (figures.py).
# Usage: experiments/calibration/run_scenarios.sh [name ...]
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
names=("$@")
if [ ${#names[@]} -eq 0 ]; then
  for f in torchbundle/conf/experiment/thesis/*.yaml; do names+=("$(basename "$f" .yaml)"); done
fi
for name in "${names[@]}"; do
  echo "== $name"
  python -m torchbundle "experiment=thesis/$name" "hydra.run.dir=outputs/thesis/$name" solver.time_limit=600 \
    > "outputs/thesis/$name.log" 2>&1 || { mkdir -p outputs/thesis; echo "failed, see outputs/thesis/$name.log"; }
  tail -1 "outputs/thesis/$name.log" | cut -c1-300
done
python experiments/calibration/figures.py "${names[@]}"
