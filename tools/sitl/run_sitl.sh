#!/bin/sh
# Run the SITL acceptance check against your own ArduCopter SITL build, confined to loopback in a
# fresh network namespace. Usage: tools/sitl/run_sitl.sh /path/to/ardupilot/build/sitl/bin/arducopter [--control]
set -eu
BIN="${1:-${ARDUPILOT_SITL:?set ARDUPILOT_SITL or pass the binary}}"
[ $# -gt 0 ] && shift
HERE="$(cd "$(dirname "$0")" && pwd)"
VENV_PY="$HERE/../../.venv/bin/python"
[ -x "$VENV_PY" ] && DEFAULT_PY="$VENV_PY" || DEFAULT_PY=python3
PY="${PYTHON:-$DEFAULT_PY}"
exec unshare -rn "$PY" "$HERE/sitl_check.py" --binary "$BIN" --keep "$@"
