#!/usr/bin/env bash
# Make .venv-<version> for one supported Blender: Debian packages if missing, then pinned wheels.
# Usage: scripts/bootstrap.sh 4.5|5.0
set -euo pipefail
version="$1"
here="$(cd "$(dirname "$0")/.." && pwd)"
venv="$here/.venv-$version"
req="$here/requirements/bpy-$version.txt"
stamp="$venv/.installed"

# bpy needs EGL/GL (Mesa's llvmpipe where there is no GPU) and a few X libraries at load time.
debs="libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libglx-mesa0 libxi6 libxxf86vm1 libxfixes3 libxrender1 libxkbcommon0 libsm6 libice6 libx11-6 libxext6"
missing=""
for d in $debs; do dpkg -s "$d" >/dev/null 2>&1 || missing="$missing $d"; done
py="$(command -v python3.11 || true)"
[ -n "$py" ] || missing="$missing python3.11 python3.11-venv"
if [ -n "$missing" ]; then
  echo "bootstrap: installing Debian packages:$missing"
  sudo_cmd=""; [ "$(id -u)" = 0 ] || sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq $missing
  py="$(command -v python3.11)"
fi

if [ -f "$stamp" ] && cmp -s "$req" "$stamp"; then exit 0; fi
echo "bootstrap: creating $venv from $req"
rm -rf "$venv"
"$py" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q -r "$req"
cp "$req" "$stamp"
