# Sourced by tools/start.sh and tools/test.sh: sets PY to the Python to install into and run.
# An active virtual environment is used as it is; otherwise .venv in the clone, created on
# first use: a stock Debian/Ubuntu Python refuses pip installs into the system (PEP 668).
# --system-site-packages lets the venv reuse packages the machine already has.
if [ -n "${VIRTUAL_ENV:-}" ]; then
    PY="$VIRTUAL_ENV/bin/python"
else
    if [ ! -x .venv/bin/python ]; then
        if ! python3 -m venv --system-site-packages .venv 2>/dev/null; then
            # Debian/Ubuntu ship venv's ensurepip in a package of its own.
            sudo=""
            if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
            export DEBIAN_FRONTEND=noninteractive
            rm -rf .venv
            $sudo apt-get install -y -qq python3-venv >/dev/null 2>&1 \
                || { $sudo apt-get update -qq && $sudo apt-get install -y -qq python3-venv; }
            python3 -m venv --system-site-packages .venv
        fi
    fi
    PY="$PWD/.venv/bin/python"
fi
