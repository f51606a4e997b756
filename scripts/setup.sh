#!/usr/bin/env bash
# Sets up everything dexdrake needs on a fresh Debian machine; safe to run again (it skips what is done).
#   - Debian packages: libusb (open3d), EGL/Mesa (headless VTK rendering), chromium (Meshcat screenshots)
#   - .venv with torch 2.13.0 (CPU build) and dexdrake installed editable with its dev extras
set -euo pipefail
cd "$(dirname "$0")/.."

apt_packages=(libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libglib2.0-0 libgomp1 chromium)
missing=()
for package in "${apt_packages[@]}"; do
    dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || missing+=("$package")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "setup: installing Debian packages: ${missing[*]}" >&2
    sudo_cmd=""
    [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
    $sudo_cmd apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv" >&2
    "$python" -m venv .venv
fi

# Reinstall the package only when its declared dependencies change.
stamp=.venv/.dexdrake-installed
wanted=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$wanted" ] || ! .venv/bin/python -c "import dexdrake" 2>/dev/null; then
    .venv/bin/python -m pip install -q --upgrade pip
    # The CPU build; other torch specs can pull a multi-GB CUDA build.
    .venv/bin/python -m pip install -q "torch==2.13.0"
    .venv/bin/python -m pip install -q -e ".[dev]"
    echo "$wanted" > "$stamp"
fi
echo "setup: ready (.venv/bin/dexdrake)" >&2
