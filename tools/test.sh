#!/usr/bin/env bash
# Install everything the tests need (Python packages, Debian's chromium for the browser tests),
# then run them all. Extra arguments go to pytest. Packages go into .venv unless a virtual
# environment is active (tools/venv.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/venv.sh
"$PY" -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[test]"
if [ ! -x /usr/bin/chromium ]; then
    # The console's browser tests drive Debian's chromium through Playwright; Playwright's own
    # browser download does not work on these machines.
    sudo=""
    if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
    export DEBIAN_FRONTEND=noninteractive
    $sudo apt-get install -y -qq chromium >/dev/null 2>&1 \
        || { $sudo apt-get update -qq && $sudo apt-get install -y -qq chromium; }
fi
set +e
"$PY" -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    echo "pytest collected no tests: treating that as a failure" >&2
    exit 1
fi
exit "$rc"
