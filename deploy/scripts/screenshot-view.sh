#!/bin/sh
# A picture of a formation in flight, as Rerun's viewer draws it (docs/view.md, "A picture").
#
#   deploy/scripts/screenshot-view.sh [OUT.png] [AT_S]
#
# Flies a 4-agent swarm (fig4-4, zenoh vehicles, 15 s) with --record, logs its scene to an
# .rrd (groundstation/view_rerun.py, with its blueprint) and renders it in Rerun's headless
# viewer at AT_S seconds into the flight (default 2.0: the formation still settling, so the
# ghost and the bearings' colours differ from the vehicles); the picture goes to OUT.png
# (default docs/img/formation-rerun.png), the .rrd beside the recording.
#
# Needs: the project's venv with rerun-sdk (`make venv`, or `pip install -e '.[rerun]'`) and
# a Vulkan driver; on a machine without a GPU, Mesa's lavapipe (Debian: `apt-get install
# mesa-vulkan-drivers`). No X server or browser. Run it from the repository's root.
# FORMATION and PYTHON override the venv's commands; on a shared machine, wrap the whole
# script in `flock /tmp/formation-heavy.lock nice -n 5 ...`.
set -eu

OUT=${1:-docs/img/formation-rerun.png}
AT=${2:-2.0}
FORMATION=${FORMATION:-.venv/bin/formation}
PYTHON=${PYTHON:-.venv/bin/python}
DIR=$(mktemp -d)

"$FORMATION" swarm --agents 4 --vehicle zenoh --duration 15 --record --record-to "$DIR/"
RECORDING=$(ls "$DIR"/*/flight.mcap)
"$PYTHON" -m groundstation.view_screenshot "$RECORDING" "$OUT" --at "$AT"
echo "recording kept in $RECORDING"
