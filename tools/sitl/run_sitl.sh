#!/bin/sh
# Run the SITL acceptance check against your own ArduCopter SITL build, confined to loopback in a
# fresh network namespace. Usage: tools/sitl/run_sitl.sh /path/to/ardupilot/build/sitl/bin/arducopter
set -eu
BIN="${1:-${ARDUPILOT_SITL:?set ARDUPILOT_SITL or pass the binary}}"
HERE="$(cd "$(dirname "$0")" && pwd)"
PY="${PYTHON:-python3}"
exec unshare -rn "$PY" "$HERE/sitl_check.py" --binary "$BIN" --keep
