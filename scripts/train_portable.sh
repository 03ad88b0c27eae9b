#!/usr/bin/env bash
# The portable model (experiment=portable: no battery, no wind inputs) trained through the
# pipeline's own stages in a scratch project root, .portable/, on the same flights and split as
# the default, then copied to models/portable.ckpt, where `mlfst evaluate --flights`, `monitor`
# and `live` find it for logs without a battery or wind (src/mlfst/choice.py). Its R1 test
# errors are printed at the end (scripts/score_split.py). `make portable` runs it.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="$root/.venv/bin"
scratch="$root/.portable"
mkdir -p "$scratch/data" "$root/models"
rm -rf "$scratch/conf"
cp -r "$root/conf" "$root/dvc.yaml" "$scratch/"
ln -sfn "$root/data/raw" "$scratch/data/raw"
export MLFST_ROOT="$scratch"
cd "$scratch"
"$bin/mlfst" params experiment=portable "$@"
for stage in prepare label split windows train; do "$bin/mlfst" "$stage"; done
cp "$scratch/models/model.ckpt" "$root/models/portable.ckpt"
echo "wrote models/portable.ckpt; its R1 test windows:"
"$bin/python" "$root/scripts/score_split.py" --split test
