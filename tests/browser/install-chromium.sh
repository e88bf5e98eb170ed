#!/usr/bin/env bash
# Debian's chromium for the console's browser tests (tests/browser), installed when it is
# missing, as tests/vcan/run-suite.sh installs QEMU: `make test` then runs what CI runs.
#
#   bash tests/browser/install-chromium.sh      # `make chromium`; test-host depends on it
#
# Root with apt-get: installs the package (about a minute). Otherwise it prints the
# command and leaves the decision to the tests: they skip naming it, or fail under
# CI=true. Env: EHSS_CHROMIUM (another browser binary), CHROMIUM_NO_INSTALL=1.
set -uo pipefail

CHROMIUM="${EHSS_CHROMIUM:-/usr/bin/chromium}"
CMD="apt-get install -y --no-install-recommends chromium"
[ -x "$CHROMIUM" ] && exit 0
if [ "${CHROMIUM_NO_INSTALL:-}" != 1 ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "browser tests: installing chromium ($CMD)"
    export DEBIAN_FRONTEND=noninteractive
    if apt-get update -q && apt-get install -y -q --no-install-recommends chromium; then
        exit 0
    fi
    echo "browser tests: the install failed; the browser tests will say so"
else
    echo "browser tests: no $CHROMIUM; install it with: sudo $CMD"
fi
exit 0
