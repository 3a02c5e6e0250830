#!/usr/bin/env bash
# Regenerate the SYNTHETIC sample bags of this folder (deterministic: same seeds, same bytes).
#   bash bags/regenerate.sh
set -euo pipefail
cd "$(dirname "$0")"
export PYTHONPATH="$(cd .. && pwd)${PYTHONPATH:+:$PYTHONPATH}"
sim() { python3 -m vertex_suspension simulate "$@"; }
rm -rf sweep slope impulse_*
sim sweep --seed 1 --out sweep
sim slope --seed 2 --out slope
for i in 0 1 2 3 4 5 6 7; do
  sim impulses --index "$i" --seed "$((10 + i))" --out "impulse_0$i"
done
# the largest impulse the model keeps within the travel, at L15's torque scale (docs/paper_fidelity.md)
sim impulses --height 0 --magnitude 16000 --corner fl --seed 30 --out impulse_l15
du -sh . | sed 's/\t.*/ in bags\//'
