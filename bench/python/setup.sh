#!/usr/bin/env bash
# Creates bench/.venv with the Python peers of trackerr-core's simulations
# (docs/performance.md, "Core mathematics"): scikit-surgerycore
# (orthogonal_procrustes) and scikit-surgerycalibration (pivot_calibration,
# sphere fitting, RANSAC). Both pinned: testdata/pivot-sksurgery/sksurgery-1.2.6.json
# holds their figures on that recording (pivot_peers.py).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/../.venv"
python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --upgrade pip
"$venv/bin/pip" install --quiet scikit-surgerycore==0.8.3 scikit-surgerycalibration==1.2.6 numpy
"$venv/bin/python" -c "import sksurgerycore, sksurgerycalibration, numpy; print('numpy', numpy.__version__)"
