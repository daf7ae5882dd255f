#!/usr/bin/env bash
# Prepare a fresh machine for Celebi: system libraries, a virtual environment, the package.
# Idempotent: rerunning only installs what is missing. Usage: bash scripts/bootstrap.sh [VENV_DIR]
set -euo pipefail
venv="${1:-.venv}"
python="${PYTHON:-python3}"

# Open3D's import needs libusb-1.0 (and libgomp); Debian/Ubuntu package names.
need_apt=()
for lib in libusb-1.0.so.0 libgomp.so.1; do
  if ! ldconfig -p 2>/dev/null | grep -q "$lib"; then
    case "$lib" in
      libusb-1.0.so.0) need_apt+=(libusb-1.0-0) ;;
      libgomp.so.1) need_apt+=(libgomp1) ;;
    esac
  fi
done
if [ "${#need_apt[@]}" -gt 0 ]; then
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${need_apt[@]}"
fi

if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q -e ".[dev,ur,realsense]"
