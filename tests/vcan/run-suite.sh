#!/usr/bin/env bash
# vcan suite entry point (`make test-vcan`): the tests under tests/vcan need a real
# SocketCAN kernel with vcan0.
#
#   bash tests/vcan/run-suite.sh              # whole suite
#   bash tests/vcan/run-suite.sh -k smoke     # a subset: extra args go to pytest
#
# 1. This host has vcan0 (socket(AF_CAN) works and `ip link show vcan0` exists):
#    runs `pytest -m vcan tests/vcan "$@"` directly.
# 2. Otherwise boots a throwaway QEMU/TCG VM with Debian's kernel, the host's / shared
#    read-only over 9p, vcan0 up, and runs the same pytest command there with the
#    host's own venv and checkout (tests/vcan/vm/harness.py; when root it installs
#    qemu-system-x86 linux-image-amd64 busybox-static can-utils if missing).
# 3. If no VM can run: prints "vcan suite: SKIPPED: <reason>" and exits 0, or 1 when
#    CI=true (CI must run the suite for real).
# Exit status is pytest's (5 = no tests collected counts as a failure).
# Env: VCAN_VM_TIMEOUT (s, default 900), VCAN_VM_NO_INSTALL=1, CI=true.
set -uo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"   # the checkout, wherever it was cloned
cd "$ROOT" || exit 1

PY="$ROOT/.venv/bin/python"
if [ ! -x "$PY" ]; then
    echo "vcan suite: FAILED: no project venv at $PY (run \`make venv\`)"
    exit 1
fi

# Native vcan0: a CAN_RAW socket can be made and bound to vcan0, and ip shows it.
if "$PY" - <<'EOF' 2>/dev/null && ip link show vcan0 >/dev/null 2>&1; then
import socket
s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
s.bind(("vcan0",))
s.close()
EOF
    echo "vcan suite: vcan0 present on this host, running without a VM"
    exec "$PY" -m pytest -m vcan tests/vcan -ra "$@"
fi

exec "$PY" "$HERE/vm/harness.py" run -- "$@"
