#!/usr/bin/env bash
# Prepare a fresh machine for Celebi: system libraries, a virtual environment, the package.
# Idempotent: rerunning only installs what is missing. Usage: bash scripts/bootstrap.sh [VENV_DIR]
set -euo pipefail
venv="${1:-.venv}"
python="${PYTHON:-python3}"

# Debian/Ubuntu package names of what is missing: Open3D's import needs libusb-1.0 and libgomp;
# `python3 -m venv` needs the python3-venv package (ensurepip) on Debian-based systems.
need_apt=()
for lib in libusb-1.0.so.0 libgomp.so.1; do
  if ! ldconfig -p 2>/dev/null | grep -q "$lib"; then
    case "$lib" in
      libusb-1.0.so.0) need_apt+=(libusb-1.0-0) ;;
      libgomp.so.1) need_apt+=(libgomp1) ;;
    esac
  fi
done
if [ ! -x "$venv/bin/python" ] && ! "$python" -c "import ensurepip, venv" >/dev/null 2>&1; then
  need_apt+=(python3-venv)
fi
if [ "${#need_apt[@]}" -gt 0 ]; then
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${need_apt[@]}"
  # Some releases name the package after the minor version (python3.12-venv).
  if ! "$python" -c "import ensurepip, venv" >/dev/null 2>&1; then
    minor="$("$python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
    DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "python${minor}-venv"
  fi
fi

if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --upgrade pip

# The RealSense driver's wheel (pyrealsense2) exists only for some platforms (x86-64 Linux and
# Windows); elsewhere the package is installed without that extra and the driver says how to add it.
extras="dev,ur"
if "$venv/bin/python" -m pip install -q --dry-run --only-binary=:all: "pyrealsense2>=2.54" >/dev/null 2>&1; then
  extras="$extras,realsense"
else
  echo "bootstrap: no pyrealsense2 wheel for $(uname -sm) / $("$venv/bin/python" -V); installing without the" \
       "'realsense' extra (the RealSense driver then reports how to install it)." >&2
fi
# CELEBI_EXTRAS adds optional extras by name, e.g. CELEBI_EXTRAS=cluster (Ray, which CI installs: .ci/run).
# Where they cannot be installed (no wheel for this Python) the package is installed without them,
# and the tests that need them are skipped, saying why.
if [ -n "${CELEBI_EXTRAS:-}" ] && ! "$venv/bin/python" -m pip install -q -e ".[$extras,$CELEBI_EXTRAS]"; then
  echo "bootstrap: could not install the extra(s) '$CELEBI_EXTRAS' for $("$venv/bin/python" -V); installing" \
       "without them (the tests that need them are skipped)." >&2
  CELEBI_EXTRAS=""
fi
if [ -z "${CELEBI_EXTRAS:-}" ]; then
  "$venv/bin/python" -m pip install -q -e ".[$extras]"
fi
